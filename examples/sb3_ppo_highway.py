"""Train a tiny stable-baselines3 PPO agent on sparsead/Highway-v0 and benchmark it closed loop.

    .venv/bin/pip install -e '.[sb3]'
    .venv/bin/python examples/sb3_ppo_highway.py --steps 4096      # trains, saves, then runs the benchmark

The benchmark is `sparsead run --suite smoke --policy eval.policies.sb3:load_sb3` with the saved model:
every closed-loop metric, the expert as the progress reference, beside constant velocity.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import time
from pathlib import Path

import gymnasium as gym

import envs  # noqa: F401  (registers sparsead/*-v0)


def main() -> int:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=4096, help="PPO environment steps (0.5 s of driving each)")
    parser.add_argument("--out", type=Path, default=Path("runs/sb3"))
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    from stable_baselines3 import PPO

    args.out.mkdir(parents=True, exist_ok=True)
    env = gym.make("sparsead/Highway-v0")
    model = PPO("MultiInputPolicy", env, n_steps=512, batch_size=64, seed=args.seed, device="cpu", verbose=0)
    start = time.perf_counter()
    model.learn(total_timesteps=args.steps, progress_bar=False)
    path = args.out / "ppo_highway.zip"
    model.save(str(path))
    print(f"trained PPO for {args.steps} steps in {time.perf_counter() - start:.0f} s -> {path}")
    sparsead = str(Path(sys.executable).with_name("sparsead"))
    return subprocess.call([sparsead, "run", "--suite", "smoke", "--policy", "eval.policies.sb3:load_sb3,constant-velocity",
                            "--policy-option", f"eval.policies.sb3:load_sb3:path={path}", "--out", str(args.out / "smoke")])


if __name__ == "__main__":
    raise SystemExit(main())
