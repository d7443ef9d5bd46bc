"""Parameter counts and milliseconds per `SparseADPolicy.act` on one CPU core, as a ratio to the
simulator's time per planning step measured in the same run.

`small` is the shipped checkpoint, with each plan selection (the learned score, and the
collision-aware rescore it ships with; trained: its detections are confident, so the motion planner gets
every agent, as in closed loop; `--checkpoint` for another), `base` untrained weights. Synthetic
observations from `envs.observation.observation_space` with 10, 50 and 100 real agents (and 30 of 48
map elements real). Then the shipped `small` (collision-aware) at 50 agents in lockstep batches
(`SparseADPolicy.act_batch`, `--batches`): milliseconds per episode's frame against `act`, and the largest
plan difference from `act`'s. Run: `.venv/bin/python bench/bench_sparsead_act.py` (about 2 minutes).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.observation import ObservationConfig, observation_space  # noqa: E402
from envs.scene import HISTORY_FRAMES  # noqa: E402
from sparsead.plan_selection import PLAN_SELECTIONS  # noqa: E402
from sparsead.policy import SparseADPolicy  # noqa: E402

SHIPPED_SMALL = Path(__file__).resolve().parents[1] / "sparsead" / "checkpoints" / "sparsead_small.safetensors"


def synthetic_observation(rng: np.random.Generator, n_agents: int, n_map: int = 30) -> dict[str, np.ndarray]:
    config = ObservationConfig(max_agents=max(n_agents, 1))
    space = observation_space(config)
    obs = {k: np.zeros(v.shape, np.float32) for k, v in space.spaces.items()}
    a = obs["agents"]
    a[:n_agents, 0:2] = rng.uniform(-50, 50, (n_agents, 2))
    a[:n_agents, 2] = rng.uniform(-np.pi, np.pi, n_agents)
    a[:n_agents, 3:5] = [4.5, 1.9]
    a[:n_agents, 5:7] = rng.normal(0, 5, (n_agents, 2))
    a[:n_agents, 7] = rng.integers(0, 4, n_agents)
    obs["agent_ids"][:n_agents] = np.arange(1, n_agents + 1)
    obs["agents_mask"][:n_agents] = 1.0
    obs["agent_history_mask"][:n_agents] = 1.0
    m, p = config.max_map_elements, config.points_per_element
    n_map = min(n_map, m)
    start = rng.uniform(-45, 45, (n_map, 1, 2))
    head = rng.uniform(-np.pi, np.pi, (n_map, 1))
    s = np.linspace(0, 40, p)[None]
    obs["map_points"][:n_map] = np.stack([start[..., 0] + s * np.cos(head), start[..., 1] + s * np.sin(head)], -1)
    obs["map_types"][:n_map] = rng.integers(0, 4, n_map)
    obs["map_mask"][:n_map] = 1.0
    obs["command"][1] = 1.0
    obs["ego_history"][:, 0] = np.arange(-HISTORY_FRAMES, 0) * 5.0  # 10 m/s, straight
    obs["ego_history_mask"][:] = 1.0
    return obs


def count(module: torch.nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


def simulator_ms_per_planning_step(scenario: str, steps: int = 20) -> float:
    """Wall time of one env step (one 0.5 s planning period of simulation, scene and observation)."""
    from envs.env import ClosedLoopEnv

    env = ClosedLoopEnv(scenario)
    obs, _ = env.reset(seed=0)
    times = []
    for _ in range(steps):
        speed = float(obs["ego_status"][0])
        plan = np.stack([speed * 0.5 * np.arange(1, 7), np.zeros(6)], axis=1)
        t0 = time.perf_counter()
        obs, _, terminated, truncated, _ = env.step(plan)
        times.append((time.perf_counter() - t0) * 1000)
        if terminated or truncated:
            obs, _ = env.reset(seed=1)
    return float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--configs", nargs="+", default=["small", "base"])
    parser.add_argument("--agents", nargs="+", type=int, default=[10, 50, 100])
    parser.add_argument("--checkpoint", type=Path, default=SHIPPED_SMALL, help="weights for `small`")
    parser.add_argument("--batches", nargs="*", type=int, default=[4, 8], help="lockstep batch sizes (act_batch)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
    simulator_ms = {}
    for scenario in ("highway-dense", "intersection-dense"):
        simulator_ms[scenario] = simulator_ms_per_planning_step(scenario)
        print(f"simulator ({scenario}): {simulator_ms[scenario]:.1f} ms per planning step "
              "(the budget act() is compared with)")
    budget_ms = min(simulator_ms.values())
    runs = [(name, selection) for name in args.configs
            for selection in (PLAN_SELECTIONS if name == "small" else ("collision-aware",))]
    for name, selection in runs:
        if name == "small" and args.checkpoint.exists():
            policy = SparseADPolicy.from_checkpoint(args.checkpoint, plan_selection=selection)
            weights = str(args.checkpoint)
        else:
            policy, weights = SparseADPolicy.untrained(name, seed=0, plan_selection=selection), "untrained"
        m = policy.model
        parts = {
            "tokens": count(m.token_source), "obstacles": count(m.obstacles),
            "map": count(m.map_perception), "motion_planner": count(m.motion_planner),
        }
        print(f"\n[{name}, plan_selection {selection}] {weights}, parameters: {count(m):,} ("
              + ", ".join(f"{k} {v:,}" for k, v in parts.items()) + ")")
        reps = 10 if name != "base" else 3
        for n in args.agents:
            frames = [synthetic_observation(rng, n) for _ in range(reps + 1)]
            policy.reset(0)
            policy.act(frames[0])  # warm-up (also fills the memory bank)
            times = []
            for obs in frames[1:]:
                t0 = time.perf_counter()
                policy.act(obs)
                times.append((time.perf_counter() - t0) * 1000)
            print(f"  {n:4d} agents: {np.median(times):8.1f} ms/act (median of {reps}, min {min(times):.1f}), "
                  f"{np.median(times) / budget_ms:.2f}x the simulator's {budget_ms:.1f} ms per planning step")
    if args.batches and args.checkpoint.exists():
        lockstep(args.checkpoint, args.batches, rng)


def lockstep(checkpoint: Path, batches: list[int], rng: np.random.Generator, agents: int = 50, frames: int = 6) -> None:
    """ms per episode's frame of `act_batch` over `act`, each episode its own synthetic frames and memory."""
    size = max(batches)
    runs = [[synthetic_observation(rng, agents) for _ in range(frames)] for _ in range(size)]
    alone_ms, alone_plans = [], []
    policy = SparseADPolicy.from_checkpoint(checkpoint)
    for run in runs:
        policy.reset(0)
        plans = []
        for obs in run:
            t0 = time.perf_counter()
            plans.append(policy.act(obs).waypoints_xy_m)
            alone_ms.append((time.perf_counter() - t0) * 1000)
        alone_plans.append(plans)
    base = float(np.median(alone_ms))
    print(f"\n[small, collision-aware, {agents} agents, lockstep] act: {base:.1f} ms per frame (median)")
    for b in batches:
        peers = [policy] + [policy.spawn() for _ in range(b - 1)]
        for peer in peers:
            peer.reset(0)
        per_frame, worst = [], 0.0
        for k in range(frames):
            t0 = time.perf_counter()
            out = policy.act_batch([runs[i][k] for i in range(b)], peers)
            per_frame.append((time.perf_counter() - t0) * 1000 / b)
            worst = max(worst, max(float(np.abs(o.waypoints_xy_m - alone_plans[i][k]).max()) for i, o in enumerate(out)))
        ms = float(np.median(per_frame[1:]))  # the first call of a batch size warms up
        print(f"  batch {b}: {ms:8.1f} ms per episode's frame, {base / ms:.2f}x act's speed; largest plan "
              f"difference from act's {worst:.1e} m")


if __name__ == "__main__":
    main()
