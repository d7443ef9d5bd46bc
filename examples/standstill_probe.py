"""Where a SparseAD checkpoint stands still, and whether its teacher would drive off from there.

    .venv/bin/python examples/standstill_probe.py --scenarios sumo-grid-dense --seeds 130-139
    .venv/bin/python examples/standstill_probe.py --checkpoint runs/x/sparsead_small.safetensors ...

The checkpoint drives each (scenario, seed) closed loop with reactive agents, as `sparsead run` does. At
every planning step where the ego stands (speed below `--standing-mps`, the plan's last waypoint within
`--plan-within-m`), the crossing-rule planner (`ExpertPolicy(use_autopilot=False)`, the teacher that
labels SUMO's DAgger frames) plans from the same state; it "would drive off" when its last waypoint lies
beyond `--drive-off-m`. At the same steps it asks how the checkpoint chose to stand: whether every
mode of the command collides with a predicted agent (the collision-aware selection's stop rule), whether
some mode drives off (beyond `--drive-off-m`), whether the learned argmax does, and the probability the
learned scores give the modes that drive off and collide with nothing. One JSON line per episode, then
the totals per scenario and the go-mode probability's quartiles where the teacher goes and where it
stays. The teacher only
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
import torch  # noqa: E402

from envs.env import ClosedLoopEnv  # noqa: E402
from eval.cli import parse_seeds  # noqa: E402
from eval.policies import make_policy  # noqa: E402
from eval.policies.expert import ExpertPolicy  # noqa: E402
from scenarios.catalog import get_scenario  # noqa: E402
from sparsead.layers import gather_rows  # noqa: E402
from sparsead.motion_planner import most_likely_trajectories  # noqa: E402
from sparsead.plan_selection import plan_collisions  # noqa: E402
from sparsead.training.data import DRIVE_OFF_M, STANDING_SPEED_MPS  # noqa: E402  (training's drive-off frames)

COUNTS = ("steps", "standing", "teacher_drives_off", "all_modes_collide", "some_mode_drives_off",
          "learned_drives_off", "learned_drives_off_with_teacher")


def mode_choice(policy, ego_length_m: float, ego_width_m: float, drive_off_m: float) -> dict:
    """How the policy's last output chose among its command's modes (see the module docstring)."""
    out = policy.last_output
    det, index = out.detections, out.motion_index
    config = policy.rescore_config
    futures = most_likely_trajectories(out.instance_trajs, out.instance_mode_logits)
    counted = (gather_rows(det.scores, index) >= config.agent_score_threshold) & ~gather_rows(det.padding, index)
    ego_size = torch.tensor([[ego_length_m, ego_width_m]], dtype=torch.float32)
    collides = plan_collisions(out.command_plans, ego_size, gather_rows(det.boxes, index), futures, counted,
                               config)[0].any(-1)  # (K,)
    goes = out.command_plans[0, :, -1].norm(dim=-1) > drive_off_m  # (K,)
    probs = torch.softmax(out.plan_logits[0, out.command[0]], -1)
    return {"all_collide": bool(collides.all()), "some_mode_goes": bool(goes.any()),
            "learned_goes": bool(goes[probs.argmax()]), "free_go_probability": float(probs[goes & ~collides].sum())}


def probe_episode(env: ClosedLoopEnv, policy, seed: int, standing_mps: float, plan_within_m: float,
                  drive_off_m: float, go_probabilities: dict[bool, list[float]]) -> dict:
    teacher = ExpertPolicy(use_autopilot=False)
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    teacher.attach(env)
    teacher.reset(seed)
    counts = dict.fromkeys(COUNTS, 0)
    info: dict = {}
    while True:
        ego = env.unwrapped.scene.ego
        plan = policy.act(obs)
        if ego.speed_mps < standing_mps and np.hypot(*plan.waypoints_xy_m[-1]) < plan_within_m:
            counts["standing"] += 1
            goes = bool(np.hypot(*teacher.act(obs).waypoints_xy_m[-1]) > drive_off_m)
            choice = mode_choice(policy, ego.length_m, ego.width_m, drive_off_m)
            counts["teacher_drives_off"] += goes
            counts["all_modes_collide"] += choice["all_collide"]
            counts["some_mode_drives_off"] += choice["some_mode_goes"]
            counts["learned_drives_off"] += choice["learned_goes"]
            counts["learned_drives_off_with_teacher"] += choice["learned_goes"] and goes
            go_probabilities[goes].append(choice["free_go_probability"])
        obs, _, terminated, truncated, info = env.step(plan.waypoints_xy_m)
        counts["steps"] += 1
        if terminated or truncated:
            break
    return {**counts, "collided": bool(info.get("collided"))}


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
    go_probabilities: dict[bool, list[float]] = {True: [], False: []}  # by whether the teacher drives off
    for scenario in args.scenarios.split(","):
        env = ClosedLoopEnv(get_scenario(scenario))
        for seed in args.seeds:
            row = probe_episode(env, policy, seed, args.standing_mps, args.plan_within_m, args.drive_off_m,
                                go_probabilities)
            print(json.dumps({"scenario": scenario, "seed": seed, **row}), flush=True)
            for key in COUNTS:
                totals[scenario][key] += row[key]
        env.close()
    for scenario, t in totals.items():
        print(f"{scenario}: stands in {t['standing']} of {t['steps']} planning steps; "
              f"the teacher would drive off from {t['teacher_drives_off']} of them; every mode collides in "
              f"{t['all_modes_collide']}, some mode drives off in {t['some_mode_drives_off']}, the learned "
              f"argmax in {t['learned_drives_off']} ({t['learned_drives_off_with_teacher']} with the teacher)")
    for goes, values in go_probabilities.items():
        if values:
            q = np.quantile(values, [0.25, 0.5, 0.75])
            print(f"probability of the collision-free modes that drive off, where the teacher "
                  f"{'drives off' if goes else 'stays'} ({len(values)} steps): quartiles "
                  f"{q[0]:.3f} / {q[1]:.3f} / {q[2]:.3f}")


if __name__ == "__main__":
    main()
