"""A stable-baselines3 model saved from our Gymnasium env, as a harness policy (`pip install -e .[sb3]`):

    sparsead run --suite smoke --policy eval.policies.sb3:load_sb3 \
        --policy-option eval.policies.sb3:load_sb3:path=runs/sb3/ppo_highway.zip
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from eval.policies.adapter import GymAgentPolicy


def load_sb3(path: Path = Path("runs/sb3/ppo_highway.zip"), algo: Literal["PPO", "SAC", "A2C", "TD3", "DDPG"] = "PPO",
             action_mode: Literal["trajectory", "control"] = "trajectory", deterministic: bool = True) -> GymAgentPolicy:
    """A stable-baselines3 model trained on sparsead/*-v0, through GymAgentPolicy."""
    try:
        import stable_baselines3
    except ImportError:
        raise ImportError("stable-baselines3 is not installed: pip install -e '.[sb3]'") from None
    if not Path(path).is_file():
        raise FileNotFoundError(f"no SB3 model at {path}")
    model = getattr(stable_baselines3, algo).load(str(path), device="cpu")
    return GymAgentPolicy(lambda obs: model.predict(obs, deterministic=deterministic)[0], action_mode=action_mode,
                          name=f"sb3-{algo.lower()}")
