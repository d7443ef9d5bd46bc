"""Ground-truth identities of track slots during training (MOTR-style track query supervision).

A track born from a detection query matched to ground-truth agent g follows g: while g is observed,
its slot is supervised with g alone; once g is gone the slot is a negative. Identities are the
harness's agent ids (`agent_ids`), kept per slot beside the model's memory and cleared with it.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from sparsead.losses import Matches

NO_IDENTITY = -1


def empty_identities(batch: int, slots: int) -> Tensor:
    return torch.full((batch, slots), NO_IDENTITY, dtype=torch.long)


def track_gt_index(identities: Tensor, agent_ids: Tensor, agents_valid: Tensor) -> Tensor:
    """(B, I) agent id of each slot, (B, A) observed agent ids and (B, A) bool -> (B, I) the observation's
    agent slot each track follows (-1: none, or its agent is not observed this frame)."""
    ids = agent_ids.round().long()
    same = (identities[:, :, None] == ids[:, None, :]) & agents_valid[:, None, :] & (identities[:, :, None] >= 0)
    return torch.where(same.any(-1), same.to(torch.int8).argmax(-1), torch.full_like(identities, -1))


def next_identities(identities: Tensor, alive: Tensor, born_from: Tensor, matches: Matches, agent_ids: Tensor,
                    num_queries: int) -> Tensor:
    """Identities after a frame: slots born this frame (`born_from` (B, I) the query, -1: not born) take
    the id of the agent their query was matched to (`matches` [(query idx, agent slot idx)]), if any;
    other live slots (`alive` (B, I)) keep theirs; dead slots lose them."""
    b = identities.shape[0]
    query_id = np.full((b, num_queries), NO_IDENTITY, dtype=np.int64)
    ids = agent_ids.round().long().cpu().numpy()
    for bi, (qi, gi) in enumerate(matches):
        query_id[bi, qi] = ids[bi, gi]
    query_id = torch.as_tensor(query_id, device=identities.device)
    born_id = torch.gather(query_id, 1, born_from.clamp_min(0))
    kept = torch.where(alive, identities, torch.full_like(identities, NO_IDENTITY))
    return torch.where(born_from >= 0, born_id, kept)
