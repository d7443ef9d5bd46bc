"""Trajectory anchors: deterministic defaults until trained, K-means fitting for training code.

Agent anchors are in each agent's own frame (x forward, y left, origin at its box centre);
planning anchors are in the ego frame, one set of modes per command (LEFT, STRAIGHT, RIGHT).
They live as buffers in the model and travel with the checkpoint.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor


def constant_turn_trajectory(speed_mps: float, yaw_rate_radps: float, steps: int, dt_s: float) -> Tensor:
    """Positions (steps, 2) at t = dt, 2 dt, ... of a constant speed / yaw-rate motion from the origin."""
    t = torch.arange(1, steps + 1, dtype=torch.float64) * dt_s
    if abs(yaw_rate_radps) < 1e-9:
        xy = torch.stack([speed_mps * t, torch.zeros_like(t)], -1)
    else:
        r = speed_mps / yaw_rate_radps
        xy = torch.stack([r * torch.sin(yaw_rate_radps * t), r * (1.0 - torch.cos(yaw_rate_radps * t))], -1)
    return xy.float()


def _from_specs(specs: list[tuple[float, float]], modes: int, steps: int, dt_s: float) -> Tensor:
    specs = (specs * math.ceil(modes / len(specs)))[:modes]
    return torch.stack([constant_turn_trajectory(v, w, steps, dt_s) for v, w in specs])


def default_agent_anchors(modes: int, steps: int, dt_s: float) -> Tensor:
    """(modes, steps, 2): straight at several speeds, then gentle left / right curves."""
    specs = [(0.0, 0.0), (4.0, 0.0), (9.0, 0.0), (15.0, 0.0), (8.0, 0.1), (8.0, -0.1), (3.0, 0.3), (3.0, -0.3)]
    return _from_specs(specs, modes, steps, dt_s)


def default_plan_anchors(modes: int, steps: int, dt_s: float) -> Tensor:
    """(3, modes, steps, 2) for the commands LEFT, STRAIGHT, RIGHT."""
    straight = [(0.0, 0.0), (4.0, 0.0), (8.0, 0.0), (12.0, 0.0), (16.0, 0.0), (22.0, 0.0), (10.0, 0.02), (10.0, -0.02)]
    left = [(5.0, 0.3), (8.0, 0.2), (3.0, 0.45), (12.0, 0.08), (0.0, 0.0), (16.0, 0.04), (6.0, 0.1), (10.0, 0.15)]
    right = [(v, -w) for v, w in left]
    return torch.stack([_from_specs(s, modes, steps, dt_s) for s in (left, straight, right)])


def kmeans_trajectories(trajectories: Tensor, k: int, iterations: int = 50, seed: int = 0) -> Tensor:
    """K-means (L2 over all points) of (N, T, 2) trajectories -> (k, T, 2) centres.

    k-means++ seeding from a seeded generator, so the result is reproducible. N must be >= k.
    """
    x = trajectories.reshape(trajectories.shape[0], -1).double()
    n = x.shape[0]
    if n < k:
        raise ValueError(f"need at least {k} trajectories, got {n}")
    g = torch.Generator().manual_seed(seed)
    centres = [x[torch.randint(n, (1,), generator=g)].squeeze(0)]
    for _ in range(1, k):
        d = torch.cdist(x, torch.stack(centres)).min(dim=1).values ** 2
        p = d / d.sum() if d.sum() > 0 else torch.full_like(d, 1.0 / n)
        centres.append(x[torch.multinomial(p, 1, generator=g)].squeeze(0))
    c = torch.stack(centres)
    for _ in range(iterations):
        assign = torch.cdist(x, c).argmin(dim=1)
        new = c.clone()
        for j in range(k):
            sel = assign == j
            if sel.any():
                new[j] = x[sel].mean(dim=0)
        if torch.allclose(new, c):
            break
        c = new
    return c.reshape(k, *trajectories.shape[1:]).float()
