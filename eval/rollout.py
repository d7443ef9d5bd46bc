"""One closed-loop episode: a policy drives an env until it terminates or time runs out."""

from __future__ import annotations

import time
import traceback
from dataclasses import dataclass, field
from typing import Callable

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
        obs = _begin(env, policy, seed, reset_options)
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
        return RolloutResult(env.unwrapped.episode_log(), steps, time.perf_counter() - start, _end_reason(info),
                             act_time_s=act_time, plans=plans)
    except Exception as err:  # one bad episode must not end the run
        return RolloutResult(None, steps, time.perf_counter() - start, "error", error=_error_detail(err),
                             act_time_s=act_time)


def _begin(env, policy: Policy, seed: int, reset_options: dict | None) -> dict:
    """Reset the env and the policy for an episode; its first observation."""
    obs, _ = env.reset(seed=seed, options=reset_options)
    # Attached after the reset: an env reused from an earlier episode may have lost the simulator
    # (libsumo is one per process) to another env since, and its reset takes it back.
    if getattr(policy, "privileged", False):
        policy.attach(env)
    policy.reset(seed)
    return obs


def _end_reason(info: dict) -> str:
    return "collision" if info["collided"] else "route_completed" if info.get("route_completed") else "time_limit"


def _error_detail(err: Exception) -> str:
    return "".join(traceback.format_exception_only(type(err), err)).strip()


def lockstep_ready(policy) -> bool:
    """Whether the policy can drive episodes in lockstep: it has `spawn` and `act_batch` (optional methods of
    the policy protocol, `envs.policy`) and says its batched plans are its own (`lockstep_exact`, default True)."""
    return (callable(getattr(policy, "act_batch", None)) and callable(getattr(policy, "spawn", None))
            and bool(getattr(policy, "lockstep_exact", True)))


@dataclass
class _Running:
    """One episode of a lockstep rollout while it runs."""

    env: object
    policy: object
    start: float
    obs: dict | None = None
    steps: int = 0
    act_time: float = 0.0
    plans: list = field(default_factory=list)
    result: RolloutResult | None = None


def rollout_lockstep(envs, policies, seeds, keep_plans: bool = False, reset_options=None,
                     on_end: Callable[[int, RolloutResult], None] | None = None) -> list[RolloutResult]:
    """`rollout` for several episodes at once, `policies[i]` driving `envs[i]` from `seeds[i]`: at every planning
    step the episodes still running plan in one `policies[0].act_batch` call (the policies are `policies[0]`
    and its `spawn`s). An episode that ends or fails leaves; the others go on. If the batched call raises,
    each episode acts alone, so that an error ends only the episode that caused it. A batched call's time
    is shared equally among its episodes. `reset_options`: one dict (or None) per episode; `on_end(i, result)`
    is called as episode i ends (to store it at once)."""
    lead = policies[0]
    options = list(reset_options) if reset_options is not None else [None] * len(envs)
    running = [_Running(env, policy, time.perf_counter()) for env, policy in zip(envs, policies)]
    index = {id(e): i for i, e in enumerate(running)}

    def ended(episode: _Running) -> None:
        if on_end is not None:
            on_end(index[id(episode)], episode.result)

    for episode, seed, option in zip(running, seeds, options):
        try:
            episode.obs = _begin(episode.env, episode.policy, seed, option)
        except Exception as err:
            _end_with_error(episode, err)
            ended(episode)
    while active := [e for e in running if e.result is None]:
        t0 = time.perf_counter()
        try:
            plans = lead.act_batch([e.obs for e in active], [e.policy for e in active])
        except Exception:
            plans = None
        share = (time.perf_counter() - t0) / len(active)
        for k, episode in enumerate(active):
            try:
                if plans is None:  # alone, so that the error is the episode's own
                    t0 = time.perf_counter()
                    plan = episode.policy.act(episode.obs)
                    episode.act_time += time.perf_counter() - t0
                else:
                    plan = plans[k]
                    episode.act_time += share
                if keep_plans:
                    episode.plans.append(plan)
                episode.obs, _, terminated, truncated, info = episode.env.step(plan.waypoints_xy_m)
                episode.steps += 1
                if terminated or truncated:
                    episode.result = RolloutResult(episode.env.unwrapped.episode_log(), episode.steps,
                                                   time.perf_counter() - episode.start, _end_reason(info),
                                                   act_time_s=episode.act_time, plans=episode.plans)
                    ended(episode)
            except Exception as err:
                _end_with_error(episode, err)
                ended(episode)
    return [e.result for e in running]


def _end_with_error(episode: _Running, err: Exception) -> None:
    episode.result = RolloutResult(None, episode.steps, time.perf_counter() - episode.start, "error",
                                   error=_error_detail(err), act_time_s=episode.act_time)
