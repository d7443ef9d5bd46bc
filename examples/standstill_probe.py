"""Where a SparseAD checkpoint stands still, and whether its teacher would drive off from there.

    .venv/bin/python examples/standstill_probe.py --scenarios sumo-grid-dense --seeds 130-139
    .venv/bin/python examples/standstill_probe.py --checkpoint runs/x/sparsead_small.safetensors ...

The checkpoint drives each (scenario, seed) closed loop with reactive agents, as `sparsead run` does. At
every planning step where the ego stands (speed below `--standing-mps`, the plan's last waypoint within
`--plan-within-m`), the crossing-rule planner (`ExpertPolicy(use_autopilot=False)`, the teacher that
labels SUMO's DAgger frames) plans from the same state; it "would drive off" when its last waypoint lies
beyond `--drive-off-m`. One JSON line per episode, then the totals per scenario. The teacher only
plans: the checkpoint's plan is the one executed. One BLAS thread, as in `sparsead run`'s workers: float
reductions differ with the thread count, and a closed loop can amplify that (measured: with 2 threads
sumo-roundabout-dense seed 139 collides at step 85, with 1 it runs its 90 steps as `sparsead run` does).
"""

from __future__ import annotations

import os

os.environ["OMP_NUM_THREADS"] = "1"  # before torch is imported, as `eval.runner._init_worker`
os.environ["MKL_NUM_THREADS"] = "1"

import argparse  # noqa: E402
import json  # noqa: E402
from collections import defaultdict  # noqa: E402

import numpy as np  # noqa: E402

from envs.env import ClosedLoopEnv  # noqa: E402
from eval.cli import parse_seeds  # noqa: E402
from eval.policies import make_policy  # noqa: E402
from eval.policies.expert import ExpertPolicy  # noqa: E402
from scenarios.catalog import get_scenario  # noqa: E402
from sparsead.training.data import DRIVE_OFF_M, STANDING_SPEED_MPS  # noqa: E402  (training's drive-off frames)


def probe_episode(env: ClosedLoopEnv, policy, seed: int, standing_mps: float, plan_within_m: float,
                  drive_off_m: float) -> dict:
    teacher = ExpertPolicy(use_autopilot=False)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    teacher.attach(env)
    teacher.reset(seed)
    steps = standing = teacher_drives_off = 0
    info: dict = {}
    while True:
        scene = env.unwrapped.scene
        plan = policy.act(obs)
        if scene.ego.speed_mps < standing_mps and np.hypot(*plan.waypoints_xy_m[-1]) < plan_within_m:
            standing += 1
            if np.hypot(*teacher.act(obs).waypoints_xy_m[-1]) > drive_off_m:
                teacher_drives_off += 1
        obs, _, terminated, truncated, info = env.step(plan.waypoints_xy_m)
        steps += 1
        if terminated or truncated:
            break
    return {"steps": steps, "standing": standing, "teacher_drives_off": teacher_drives_off,
            "collided": bool(info.get("collided"))}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--checkpoint", default=None, help="SparseAD checkpoint (default: the shipped one)")
    parser.add_argument("--scenarios", default="sumo-grid-dense,sumo-intersection-dense,sumo-roundabout-dense,"
                                                "sumo-merge-dense")
    parser.add_argument("--seeds", type=parse_seeds, default=parse_seeds("130-139"))
    parser.add_argument("--standing-mps", type=float, default=STANDING_SPEED_MPS)
    parser.add_argument("--plan-within-m", type=float, default=1.0)
    parser.add_argument("--drive-off-m", type=float, default=DRIVE_OFF_M)
    args = parser.parse_args()
    policy = make_policy("sparsead", **({"checkpoint": args.checkpoint} if args.checkpoint else {}))
    totals: dict[str, dict[str, int]] = defaultdict(lambda: defaultdict(int))
    for scenario in args.scenarios.split(","):
        env = ClosedLoopEnv(get_scenario(scenario))
        for seed in args.seeds:
            row = probe_episode(env, policy, seed, args.standing_mps, args.plan_within_m, args.drive_off_m)
            print(json.dumps({"scenario": scenario, "seed": seed, **row}), flush=True)
            for key in ("steps", "standing", "teacher_drives_off"):
                totals[scenario][key] += row[key]
        env.close()
    for scenario, t in totals.items():
        print(f"{scenario}: stands in {t['standing']} of {t['steps']} planning steps; "
              f"the teacher would drive off from {t['teacher_drives_off']} of them")


if __name__ == "__main__":
    main()
