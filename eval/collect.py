"""`sparsead collect`: expert episodes from both simulators into dataset shards.

Sources (see `envs.shards`): `expert`, the expert's own run (its logged future is the label);
`dart`, the expert's plans executed under `ControlNoise` (labels: the expert's plan from each
perturbed state); `dagger`, another policy drives and the expert labels every state it visits.
On SUMO the expert is SUMO's own driver, which plans nothing we can read, so SUMO gives clean
`expert` episodes (a perturbed or policy-driven SUMO episode is refused with a clear error) unless
`expert_options` turn its autopilot off: then our own planner (`ExpertPolicy`) labels the states.
Each episode runs in a worker and is written as it ends; a rerun skips the shards already there.
"""

from __future__ import annotations

import re
import time
import traceback
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from envs.factory import capabilities
from envs.observation import ObservationConfig
from envs.perturbation import ControlNoise, PerturbedControls
from envs.provenance import git_commit
from envs.shards import (
    SOURCES,
    SPLITS,
    EpisodeMeta,
    agent_future_labels,
    ego_future_labels,
    save_episode,
    shard_key,
    shard_path,
)


@dataclass(frozen=True)
class CollectTask:
    scenario: str
    seed: int
    split: str
    source: str = "expert"
    out_dir: str = "data/expert"
    noise: ControlNoise | None = None  # dart only
    driver: str = "expert"  # dagger: the policy that drives
    driver_options: tuple = ()  # (key, value) pairs for `make_policy`
    expert_options: tuple = ()  # e.g. (("use_autopilot", False),): our planner labels SUMO states
    tag: str = ""  # names a collection round in the shard's file, so a second DAgger round sits beside the first
    ego_history_at_start: str = ObservationConfig.ego_history_at_start  # the env's default unless asked

    def __post_init__(self) -> None:
        if self.split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {self.split!r}")
        if self.source not in SOURCES:
            raise ValueError(f"source must be one of {SOURCES}, got {self.source!r}")
        if self.tag and not re.fullmatch(r"[a-z0-9][a-z0-9-]*", self.tag):
            raise ValueError(f"tag must be lower-case letters, digits and '-', got {self.tag!r}")
        ObservationConfig(ego_history_at_start=self.ego_history_at_start)  # refuses an unknown one, by name

    @property
    def key(self) -> str:
        return shard_key(self.scenario, self.seed, self.source, self.tag)

    @property
    def path(self) -> Path:
        return shard_path(self.out_dir, self.key)


class LabelledDriver:
    """The policy a collection rollout runs: `driver` drives, and at every frame the expert's own plan
    from that state (the label) and the observation are kept. Privileged: attaching it attaches the
    expert (and a privileged driver) to the env, after each reset as `rollout` does."""

    privileged = True

    def __init__(self, driver, expert):
        self.driver, self.expert = driver, expert
        self.name = getattr(driver, "name", "driver")
        self.frames: list[dict] = []
        self.expert_plans: list[np.ndarray] = []
        self.driven: list[np.ndarray] = []

    def attach(self, env) -> None:
        self.expert.attach(env)
        if self.driver is not self.expert and getattr(self.driver, "privileged", False):
            self.driver.attach(env)

    def reset(self, seed: int | None) -> None:
        self.expert.reset(seed)
        if self.driver is not self.expert:
            self.driver.reset(seed)
        self.frames, self.expert_plans, self.driven = [], [], []

    def act(self, observation: dict):
        expert_plan = self.expert.act(observation)
        plan = expert_plan if self.driver is self.expert else self.driver.act(observation)
        self.frames.append(observation)
        self.expert_plans.append(expert_plan.waypoints_xy_m)
        self.driven.append(plan.waypoints_xy_m)
        return plan


def collect_episode(task: CollectTask) -> dict:
    """Drive one episode, label its frames and write its shard; returns a status record (never raises)."""
    from envs.env import ClosedLoopEnv, EnvConfig
    from eval.policies import make_policy
    from eval.rollout import rollout
    from scenarios.catalog import get_scenario

    record = {"key": task.key, "scenario": task.scenario, "seed": task.seed, "source": task.source,
              "split": task.split, "status": "failed", "error": "", "frames": 0, "wall_time_s": 0.0}
    start = time.perf_counter()
    env = None
    try:
        spec = get_scenario(task.scenario)
        env = ClosedLoopEnv(spec, EnvConfig(observation=ObservationConfig(ego_history_at_start=task.ego_history_at_start)))
        expert = make_policy("expert", **dict(task.expert_options))
        expert.attach(env)
        autopilot = getattr(expert, "_autopilot", False)
        if task.source != "expert" and autopilot:
            raise ValueError(f"{task.scenario}: source {task.source!r} needs an expert that plans from any state; "
                             f"on {spec.simulator} the expert is the simulator's driver (use source 'expert')")
        driver = expert if task.source != "dagger" else make_policy(task.driver, **dict(task.driver_options))
        if task.source == "dart":
            env.backend = PerturbedControls(env.backend, task.noise or ControlNoise())
        labelled = LabelledDriver(driver, expert)
        result = rollout(env, labelled, task.seed)
        if result.end_reason == "error":
            raise RuntimeError(result.error)
        frames, expert_plans, driven, end_reason = labelled.frames, labelled.expert_plans, labelled.driven, result.end_reason
        log = result.log
        tpp = spec.ticks_per_plan
        frame_ticks = np.arange(len(frames)) * tpp
        stacked = {k: np.stack([f[k] for f in frames]) for k in frames[0]}
        ego_xy, ego_yaw, ego_valid = ego_future_labels(log, frame_ticks, tpp)
        agent_xy, agent_valid = agent_future_labels(log, frame_ticks, tpp, stacked["agent_ids"], stacked["agents_mask"])
        expert_plans = np.stack(expert_plans)
        if task.source == "expert":
            target, target_valid = ego_xy, ego_valid
        else:  # the expert's answer from the state actually visited
            target, target_valid = expert_plans, np.ones(ego_valid.shape, dtype=bool)
        labels = {
            "frame_tick": frame_ticks, "frame_time_s": frame_ticks * log.dt_s,
            "ego_future_xy_m": ego_xy.astype(np.float32), "ego_future_yaw_rad": ego_yaw.astype(np.float32),
            "ego_future_valid": ego_valid, "agent_futures_xy_m": agent_xy.astype(np.float32),
            "agent_futures_valid": agent_valid, "plan_target_xy_m": target.astype(np.float32),
            "plan_target_valid": target_valid, "driven_plan_xy_m": np.stack(driven).astype(np.float32),
        }
        meta = EpisodeMeta(
            scenario=task.scenario, seed=task.seed, simulator=spec.simulator, family=spec.family, source=task.source,
            split=task.split, frames=len(frames), ticks=log.num_ticks, sim_dt_s=log.dt_s, ticks_per_plan=tpp,
            end_reason=end_reason, driver=getattr(driver, "name", task.driver),
            noise=asdict(task.noise or ControlNoise()) if task.source == "dart" else {}, code_commit=git_commit(),
            ego_history_at_start=task.ego_history_at_start, labeller_options=dict(task.expert_options),
        )
        save_episode(task.path, meta, stacked, labels, log)
        record.update(status="ok", frames=len(frames), end_reason=end_reason, simulator=spec.simulator)
    except Exception as err:  # one bad episode must not end the collection
        record["error"] = "".join(traceback.format_exception_only(type(err), err)).strip()
    finally:
        if env is not None:
            env.close()
    record["wall_time_s"] = time.perf_counter() - start
    return record


def failed_collect_record(task: CollectTask, error: str) -> dict:
    return {"key": task.key, "scenario": task.scenario, "seed": task.seed, "source": task.source,
            "split": task.split, "status": "failed", "error": error, "frames": 0, "wall_time_s": 0.0}


def plan_collection(scenarios, seeds_by_split: dict[str, tuple[int, ...]], out_dir: str, sources=("expert",),
                    noise: ControlNoise | None = None, driver: str = "expert", driver_options: tuple = (),
                    simulator_of: dict[str, str] | None = None, expert_options: tuple = (),
                    tag: str = "", ego_history_at_start: str = "empty") -> list[CollectTask]:
    """Every (scenario, seed, source) task; perturbed sources only where the expert plans (highway-env,
    or SUMO when `expert_options` turn SUMO's autopilot off)."""
    planner_on_sumo = dict(expert_options).get("use_autopilot", True) is False
    tasks = []
    for split, seeds in seeds_by_split.items():
        for scenario in scenarios:
            for seed in seeds:
                for source in sources:
                    simulator = (simulator_of or {}).get(scenario)
                    if (source != "expert" and simulator is not None and not planner_on_sumo
                            and capabilities(simulator).expert_is_autopilot):
                        continue
                    tasks.append(CollectTask(scenario, seed, split, source, str(out_dir),
                                             noise if source == "dart" else None, driver, driver_options,
                                             expert_options if source != "expert" else (),
                                             tag if source != "expert" else "", ego_history_at_start))
    return tasks
