"""A tiny model overfits a handful of consistent synthetic frames: planning L2 falls by 10x.

Four road scenes (the ego follows a lead vehicle at its own speed, so the plan is readable from
the scene), the full SparseAD loss, 200 Adam steps on one thread (about 10-15 s).
"""

import time

import numpy as np
import torch

from sparsead.batch import stack_observations
from sparsead.losses import SparseADLoss, plan_l2
from tests.sparsead.conftest import build_model
from tests.sparsead.synth import road_scene, sample_targets

STEPS = 200
FRAMES = 4


def test_tiny_overfits_a_few_frames():
    rng = np.random.default_rng(7)
    samples = [road_scene(rng, n_agents=4) for _ in range(FRAMES)]
    model = build_model("tiny", seed=0, noise_in_train=False)
    batch = stack_observations([s.obs for s in samples])
    tgt = sample_targets(samples, batch, model.config)
    loss_fn = SparseADLoss(model.config)

    def l2() -> tuple[float, float]:
        """(chosen-plan L2, best-mode L2) in metres."""
        model.eval()
        with torch.no_grad():
            out = model(batch, update_memory=False)
        best = (out.command_plans - tgt.ego_future[:, None]).norm(dim=-1).mean(-1).min(-1).values.mean()
        return float(plan_l2(out, tgt)), float(best)

    before, before_best = l2()
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    t0 = time.perf_counter()
    model.train()
    first = None
    for _ in range(STEPS):
        terms = loss_fn(model(batch, update_memory=False), tgt)
        first = first if first is not None else float(terms["total"].detach())
        opt.zero_grad()
        terms["total"].backward()
        opt.step()
    elapsed = time.perf_counter() - t0
    after, after_best = l2()
    print(f"plan L2 {before:.3f} m -> {after:.3f} m (best mode {before_best:.2f} -> {after_best:.2f}) in {elapsed:.1f} s")
    assert after < before / 10.0, (before, after)
    assert after_best < before_best / 10.0, (before_best, after_best)
    assert float(terms["total"].detach()) < first / 5.0  # every task learns, not only the plan
