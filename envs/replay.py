"""Non-reactive agents: the other road users replay a logged episode while the policy drives the ego.

`LoggedAgents(log)` serves the agents of an `EpisodeLog` tick by tick (tick k = `log.time_s[k]`,
`log.dt_s` seconds apart, the simulator rate). `ClosedLoopEnv.reset(options={"replay_log": ...})`
uses it in place of the simulator's traffic, which the backend then switches off: the logged agents
drive on exactly as logged, whatever the ego does (METRICS.md, "Reactive vs non-reactive").
"""

from __future__ import annotations

import numpy as np

from envs.episode_log import EpisodeLog
from envs.scene import AgentsSnapshot, EgoState, Route, StaticMap

DT_TOLERANCE_S = 1e-9
START_TOLERANCE_M = 0.05  # the ego's start may differ by this much from the log's (same scenario and seed)
ROUTE_TOLERANCE_M = 0.5
AREA_TOLERANCE = 1e-6  # relative, on the drivable area's area and extent


class LoggedAgents:
    """The agents of `log`, tick by tick; `scenario` (optional) names the scenario the log came from.

    Validates the log's structure on construction (`ValueError` naming the field, `TypeError` for
    anything but an `EpisodeLog`). `check_matches`
    then checks it against the episode that is to replay it.
    """

    def __init__(self, log: EpisodeLog, scenario: str | None = None):
        _check_structure(log)
        self.log = log
        self.scenario = scenario
        self._ids = np.asarray(log.agent_ids, dtype=np.int64)
        self._classes = np.asarray(log.agent_classes, dtype=np.int64)

    @property
    def num_ticks(self) -> int:
        return self.log.num_ticks

    @property
    def dt_s(self) -> float:
        return float(self.log.dt_s)

    def snapshot(self, tick: int) -> AgentsSnapshot:
        """Exactly the agents valid at `tick` (0 = the episode's first state), in log slot order.

        Beyond the log's last tick (the logged episode ended earlier: collision, route completed,
        time limit) no agent exists any more and the snapshot is empty.
        """
        if tick < 0:
            raise ValueError(f"tick must be >= 0, got {tick}")
        if tick >= self.num_ticks:
            return AgentsSnapshot.empty()
        slots = np.flatnonzero(self.log.agent_valid[tick])
        return AgentsSnapshot(
            ids=self._ids[slots].copy(),
            classes=self._classes[slots].copy(),
            boxes=np.array(self.log.agent_boxes[tick, slots], dtype=np.float64),
            velocities_xy_mps=np.array(self.log.agent_velocities_xy_mps[tick, slots], dtype=np.float64),
        )

    def check_matches(self, scenario: str, sim_dt_s: float, static_map: StaticMap, route: Route,
                      ego: EgoState) -> None:
        """Raise `ValueError` unless the log can be replayed in this episode: same scenario name (when
        `self.scenario` is given), simulator tick, map, ego start and route (same scenario and seed)."""
        log = self.log
        where = "replay log"
        if self.scenario is not None and self.scenario != scenario:
            raise ValueError(f"{where} is from scenario {self.scenario!r}, this episode is {scenario!r}")
        if abs(log.dt_s - sim_dt_s) > DT_TOLERANCE_S:
            raise ValueError(f"{where}: dt_s {log.dt_s} s does not match the backend's tick {sim_dt_s} s "
                             f"(logged at another simulator rate)")
        if not _same_area(log.drivable_area, static_map.drivable_area):
            raise ValueError(f"{where}: drivable_area differs from this episode's map (log from another scenario)")
        offset = float(np.hypot(*(log.ego_boxes[0, :2] - ego.xy)))
        if offset > START_TOLERANCE_M:
            raise ValueError(f"{where}: ego_boxes[0] starts {offset:.2f} m from this episode's ego "
                             f"(log from another scenario or seed)")
        if abs(log.route_length_m - route.length_m) > ROUTE_TOLERANCE_M:
            raise ValueError(f"{where}: route_length_m {log.route_length_m:.1f} m, this episode's route is "
                             f"{route.length_m:.1f} m (log from another scenario or seed)")


def _check_structure(log: EpisodeLog) -> None:
    def fail(field_name: str, problem: str) -> None:
        raise ValueError(f"replay log: field '{field_name}': {problem}")

    if not isinstance(log, EpisodeLog):
        raise TypeError(f"replay log must be an EpisodeLog, got {type(log).__name__}")
    if not (np.isfinite(log.dt_s) and log.dt_s > 0):
        fail("dt_s", f"must be a positive number, got {log.dt_s}")
    t = log.num_ticks
    if t == 0:
        fail("time_s", "the log has no ticks")
    if not np.allclose(log.time_s, np.arange(t) * log.dt_s, rtol=0.0, atol=1e-6):
        fail("time_s", f"must be 0, dt_s, 2 dt_s, ... (one row per simulator tick of {log.dt_s} s)")
    n = len(log.agent_ids)
    expected = {"agent_classes": (n,), "agent_boxes": (t, n, 5), "agent_velocities_xy_mps": (t, n, 2),
                "agent_valid": (t, n), "ego_boxes": (t, 5)}
    for name, shape in expected.items():
        if np.shape(getattr(log, name)) != shape:
            fail(name, f"shape {np.shape(getattr(log, name))}, expected {shape} (T={t} ticks, N={n} agents)")
    if len(np.unique(log.agent_ids)) != n:
        fail("agent_ids", "ids must be unique (one slot per agent)")
    valid = np.asarray(log.agent_valid, dtype=bool)
    if not (np.isfinite(log.agent_boxes[valid]).all() and np.isfinite(log.agent_velocities_xy_mps[valid]).all()):
        fail("agent_boxes", "valid entries must be finite")


def _same_area(a, b) -> bool:
    """A cheap map fingerprint: area and extent (an exact geometry comparison costs far more)."""
    scale = max(1.0, float(b.area))
    if abs(float(a.area) - float(b.area)) > AREA_TOLERANCE * scale:
        return False
    extent = max(1.0, float(np.ptp(np.asarray(b.bounds).reshape(2, 2), axis=0).max()))
    return bool(np.allclose(a.bounds, b.bounds, rtol=0.0, atol=AREA_TOLERANCE * extent + 1e-6))
