"""Observed agents (the harness's ids) <-> decoded obstacle instances, for per-agent outputs.

The harness wants predictions keyed by its `agent_ids`; SparseAD predicts for its own decoded
instances. Each real observed agent is matched one-to-one (Hungarian) to an instance by
cost = centre distance + w * (1 - score), gated by distance and a minimum score.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.optimize import linear_sum_assignment
from torch import Tensor

_FORBIDDEN = 1e9


def associate_agents(
    agent_xy: Tensor,  # (B, A, 2) observed agents, metres
    agent_valid: Tensor,  # (B, A) bool
    inst_xy: Tensor,  # (B, N, 2) decoded instances
    inst_scores: Tensor,  # (B, N)
    inst_valid: Tensor,  # (B, N) bool
    gate_m: float,
    min_score: float,
    score_weight: float,
) -> tuple[Tensor, Tensor]:
    """Returns index (B, A) long into the instances (-1: none) and matched (B, A) bool."""
    b, a = agent_valid.shape
    index = torch.full((b, a), -1, dtype=torch.long)
    ax = agent_xy.detach().float().cpu().numpy()
    ix = inst_xy.detach().float().cpu().numpy()
    sc = inst_scores.detach().float().cpu().numpy()
    av = agent_valid.detach().cpu().numpy()
    iv = (inst_valid & (inst_scores >= min_score)).detach().cpu().numpy()
    for bi in range(b):
        ai = np.flatnonzero(av[bi])
        ii = np.flatnonzero(iv[bi])
        if len(ai) == 0 or len(ii) == 0:
            continue
        dist = np.linalg.norm(ax[bi][ai][:, None, :] - ix[bi][ii][None, :, :], axis=-1)
        cost = dist + score_weight * (1.0 - sc[bi, ii])[None]
        cost = np.where(dist <= gate_m, cost, _FORBIDDEN)
        cost = np.nan_to_num(cost, nan=_FORBIDDEN, posinf=_FORBIDDEN, neginf=_FORBIDDEN)
        rows, cols = linear_sum_assignment(cost)
        ok = cost[rows, cols] < _FORBIDDEN
        index[bi, ai[rows[ok]]] = torch.as_tensor(ii[cols[ok]], dtype=torch.long)
    index = index.to(agent_xy.device)
    return index, index >= 0
