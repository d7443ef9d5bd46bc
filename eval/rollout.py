"""One closed-loop episode: a policy drives an env until it terminates or time runs out."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field

from envs.episode_log import EpisodeLog
from envs.policy import Policy


@dataclass
class RolloutResult:
    log: EpisodeLog | None
    steps: int
    wall_time_s: float
    end_reason: str  # collision | route_completed | time_limit | error
    error: str = ""
    act_time_s: float = 0.0  # total time spent in policy.act
    plans: list = field(default_factory=list)  # PlannedTrajectory per step, when kept


def rollout(env, policy: Policy, seed: int, keep_plans: bool = False, reset_options: dict | None = None) -> RolloutResult:
    """Run one episode; any exception ends it with `end_reason='error'` and the message kept.

    `reset_options` go to `env.reset` (e.g. `{"replay_log": log}` for non-reactive agents)."""
    start = time.perf_counter()
    steps, act_time, plans = 0, 0.0, []
    try:
        obs, info = env.reset(seed=seed, options=reset_options)
        # Attached after the reset: an env reused from an earlier episode may have lost the simulator
        # (libsumo is one per process) to another env since, and its reset takes it back.
        if getattr(policy, "privileged", False):
            policy.attach(env)
        policy.reset(seed)
        while True:
            t0 = time.perf_counter()
            plan = policy.act(obs)
            act_time += time.perf_counter() - t0
            if keep_plans:
                plans.append(plan)
            obs, _, terminated, truncated, info = env.step(plan.waypoints_xy_m)
            steps += 1
            if terminated or truncated:
                break
        reason = "collision" if info["collided"] else "route_completed" if info.get("route_completed") else "time_limit"
        return RolloutResult(env.unwrapped.episode_log(), steps, time.perf_counter() - start, reason,
                             act_time_s=act_time, plans=plans)
    except Exception as err:  # one bad episode must not end the run
        detail = "".join(traceback.format_exception_only(type(err), err)).strip()
        return RolloutResult(None, steps, time.perf_counter() - start, "error", error=detail, act_time_s=act_time)
