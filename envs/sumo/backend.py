"""SUMO backend through libsumo: real traffic (car-following, lane changes, signals) around an ego
that the harness drives with a kinematic bicycle, or that SUMO's own driver model drives.

Usage:

    backend = SumoBackend(spec)          # spec.simulator == "sumo"; builds/caches the network
    backend.reset(seed=3)                # start SUMO, warm the traffic up, insert the ego
    for _ in range(n):
        backend.set_ego_control(acceleration_mps2=0.5, steering_rad=0.0)
        backend.tick()
        ego, agents = backend.ego_state(), backend.agents()
    backend.close()

Per episode: `libsumo.start` (one simulation per process: a backend that resets closes whatever
simulation was running, also one of another `SumoBackend`, which then fails with `SimulatorError`),
`warmup_s` of traffic, then the vehicle "ego" is added on the route of its start (`ego_route`, or the one of
`ego_starts` the seed draws) and the simulation stepped until
it is in. From then on, unless the autopilot is on, SUMO does not drive the ego: speed mode and lane
change mode are 0 and every tick the backend integrates its own bicycle state (whose centre moves
along its heading, as SUMO's vehicles move: `envs.sumo.kinematics`) and places the car
with `moveToXY(keepRoute=2)`, so the other vehicles see it and react through car-following.

Every libsumo failure inside the backend's calls surfaces as `envs.backend.SimulatorError` with
SUMO's message. A crash of the SUMO library itself (a segmentation fault) takes the process with it;
the runner's process isolation has to deal with that.
"""

from __future__ import annotations

import contextlib
import functools
import io
import math
import shutil
import tempfile
import weakref
from pathlib import Path

import numpy as np

from envs.backend import AutopilotBackend, SimulatorError
from envs.scene import AgentClass, AgentsSnapshot, EgoState, Route, StaticMap, TrafficLight
from envs.sumo import convert
from envs.sumo.demand import (
    EGO_ID,
    EGO_TYPE,
    FOREVER_S,
    PARKED_PREFIX,
    PARKED_SIZE_M,
    QUEUED_PREFIX,
    STEP_OUT_ID,
    STEP_OUT_TYPE,
    DemandError,
    ego_route_id,
    queue_positions_m,
    random_trips_file,
    random_walks_file,
    write_routes_file,
)
from envs.sumo.kinematics import BicycleState, bicycle_step
from envs.sumo.netbuild import NetworkBuildError, build_network
from envs.sumo.netmap import Link, RouteLaneChoice, net_index
from scenarios.sumo_params import SumoParams, start_fields
from scenarios.spec import ScenarioError, ScenarioSpec


@functools.lru_cache(maxsize=1)
def libsumo():
    """The libsumo module, imported once (its import prints a pyarrow warning to stdout: swallowed)."""
    with contextlib.redirect_stdout(io.StringIO()):
        import libsumo as module
    return module


def _sumo_errors() -> tuple[type[BaseException], ...]:
    ls = libsumo()
    return (ls.TraCIException, ls.FatalTraCIError)


# SUMO signal characters -> scene lights. 'u' (red-yellow) and 's' (stop, then go) oblige a stop.
_SIGNAL = {
    "G": TrafficLight.GREEN, "g": TrafficLight.GREEN,
    "y": TrafficLight.YELLOW, "Y": TrafficLight.YELLOW,
    "r": TrafficLight.RED, "R": TrafficLight.RED, "u": TrafficLight.RED, "s": TrafficLight.RED,
    "o": TrafficLight.NONE, "O": TrafficLight.NONE,
}
_RED_FOR_VIOLATION = frozenset("rRu")  # 's' allows passing after a stop, not checked here
_PERMISSIVENESS = {TrafficLight.GREEN: 3, TrafficLight.YELLOW: 2, TrafficLight.RED: 1, TrafficLight.NONE: 0}

STEP_OUT_ONSET_FIELDS = ("onset_at_s", "distance_at_onset_m", "ego_speed_at_onset_mps")
_CLASS_OF_VCLASS = {"pedestrian": AgentClass.PEDESTRIAN, "bicycle": AgentClass.CYCLIST}
_INVALID_POS = -1e9  # libsumo reports -2^30 for vehicles not on the road (teleporting)

_owner: object | None = None  # token of the backend whose simulation libsumo holds


class SumoBackend(AutopilotBackend):
    """One SUMO scenario; see the module docstring."""

    # SUMO's vehicles move along their angle; so does the ego. Otherwise a plan shaped like SUMO's driver's
    # future (it leaves along the heading) is driven on a wider arc than planned, about 1.3 times the radius.
    ego_centre_slips = False

    def __init__(self, spec: ScenarioSpec):
        if spec.simulator != "sumo":
            raise ValueError(f"SumoBackend needs a sumo scenario, got simulator {spec.simulator!r}")
        self.spec = spec
        self.params = SumoParams.from_spec(spec)
        self.sim_dt_s = 1.0 / float(spec.sim_hz)
        self.ego_wheelbase_m = self.params.ego_wheelbase_m
        try:
            self._net = build_network(self.params.network)
        except NetworkBuildError as err:
            raise ScenarioError(spec.source, "params.network", str(err)) from None
        self._index = net_index(str(self._net.net_file))
        self._check_against_network()

        self._workdir = Path()
        self._finalizer: weakref.finalize | None = None
        self._ensure_workdir()
        # Signals: links per incoming lane.
        self._signal_links: list[Link] = self._index.signalised_links()
        self._tls_ids = sorted({l.tls_id for l in self._signal_links})
        self._signal_links_from: dict[str, list[Link]] = {}
        for link in self._signal_links:
            self._signal_links_from.setdefault(link.from_lane, []).append(link)
        self._starts = self.params.starts()
        self._start_routes: dict[int, tuple[Route, RouteLaneChoice, dict[str, list[Link]]]] = {}
        self._use_start(0)

        self._token: object | None = None
        self._traffic = True
        self._reset_episode_state()

    def _use_start(self, index: int) -> None:
        """Make start `index` the episode's: its route, lane choice and, per incoming lane, the links of
        that lane the route takes (for its lights). Built once per start."""
        if index not in self._start_routes:
            start = self._starts[index]
            route, choice = self._index.route(start.route, start.depart_lane)
            route_next = dict(zip(start.route[:-1], start.route[1:]))
            lane_light_links: dict[str, list[Link]] = {}
            for lane, links in self._signal_links_from.items():
                nxt = route_next.get(self._index.lanes[lane].edge_id)
                on_route = [l for l in links if nxt is not None and self._index.lanes[l.to_lane].edge_id == nxt]
                lane_light_links[lane] = on_route or links
            self._start_routes[index] = (route, choice, lane_light_links)
        self._start_index = index
        self._start = self._starts[index]
        self._route, self._route_choice, self._lane_light_links = self._start_routes[index]

    def _ensure_workdir(self) -> None:
        if self._finalizer is not None and self._finalizer.alive:
            return
        self._workdir = Path(tempfile.mkdtemp(prefix="sparsead-sumo-"))
        self._finalizer = weakref.finalize(self, shutil.rmtree, str(self._workdir), True)
        self._routes_file = write_routes_file(self.params, self._workdir / "episode.rou.xml", self._lane_length_m)

    def _lane_length_m(self, edge: str, index: int) -> float:
        """Length of lane `index` (SUMO's) of `edge` along its shape."""
        lane = next(l for l in self._index.edge_lanes[edge] if self._index.lanes[l].index == index)
        return float(np.linalg.norm(np.diff(self._index.lanes[lane].shape_xy_m, axis=0), axis=1).sum())

    # --------------------------------------------------------------------------- validation

    def _check_against_network(self) -> None:
        p, src, idx = self.params, self.spec.source, self._index
        for name, start in start_fields(p):
            problem = idx.check_route(start.route)
            if problem:
                raise ScenarioError(src, name("route"), f"{problem} (network '{p.network}')")
            depart_lane = idx.car_lane(start.route[0], start.depart_lane)
            if depart_lane is None:
                car_lanes = [idx.lanes[l].index for l in idx.edge_lanes[start.route[0]]]
                raise ScenarioError(src, name("depart_lane"),
                                    f"edge '{start.route[0]}' has no lane {start.depart_lane} that cars may use "
                                    f"(those are {car_lanes})")
            length = float(np.linalg.norm(np.diff(idx.lanes[depart_lane].shape_xy_m, axis=0), axis=1).sum())
            if start.depart_pos_m > length:
                raise ScenarioError(src, name("depart_pos_m"),
                                    f"edge '{start.route[0]}' is {length:.1f} m long, got {start.depart_pos_m}")
        for i, flow in enumerate(p.flows):
            name = f"params.flows[{i}]"
            if flow.route:
                problem = idx.check_route(flow.route)
                if problem:
                    raise ScenarioError(src, f"{name}.route", problem)
            else:
                for field_name in ("from_edge", "to_edge"):
                    edge = getattr(flow, field_name)
                    if edge not in idx.edge_lanes:
                        raise ScenarioError(src, f"{name}.{field_name}", f"edge '{edge}' is not in network '{p.network}'")
                if not idx.reachable(flow.from_edge, flow.to_edge):
                    raise ScenarioError(src, f"{name}.to_edge", f"no route from '{flow.from_edge}' to '{flow.to_edge}'")
            if isinstance(flow.depart_lane, int):
                first = flow.route[0] if flow.route else flow.from_edge
                if flow.depart_lane >= idx.edge_lane_count[first]:
                    raise ScenarioError(src, f"{name}.depart_lane", f"edge '{first}' has {idx.edge_lane_count[first]} lane(s)")
        signalised_from = {link.from_lane for link in idx.signalised_links()}
        for i, queue in enumerate(p.red_light_queues):
            name = f"params.red_light_queues[{i}]"
            lane = idx.car_lane(queue.edge, queue.lane)
            if lane is None:
                raise ScenarioError(src, f"{name}.lane", f"edge '{queue.edge}' has no lane {queue.lane} that cars may use")
            if lane not in signalised_from:
                raise ScenarioError(src, f"{name}.lane", f"lane '{lane}' does not end at a traffic light")
            if any((q.edge, q.lane) == (queue.edge, queue.lane) for q in p.red_light_queues[:i]):
                raise ScenarioError(src, f"{name}.lane", f"another queue stands on lane '{lane}' (one per lane)")
            last = queue_positions_m(queue, self._lane_length_m(queue.edge, queue.lane))[-1]
            if last < PARKED_SIZE_M[queue.vehicle_class][0]:
                raise ScenarioError(src, f"{name}.vehicles", f"{queue.vehicles} vehicles do not fit on lane '{lane}' "
                                    f"({self._lane_length_m(queue.edge, queue.lane):.1f} m)")

    # ------------------------------------------------------------------------------ episode

    def _reset_episode_state(self) -> None:
        self._control = (0.0, 0.0)
        self._state: BicycleState | None = None
        self._autopilot = False
        self._agent_ids: dict[str, int] = {}  # "v:<sumo id>" / "p:<sumo id>" -> agent id, in order of first sight
        self._vehicles: dict[str, tuple[int, int, float, float]] = {}  # sumo id -> (agent id, class, length, width)
        self._persons: dict[str, tuple[int, int, float, float]] = {}
        self._agents_cache: AgentsSnapshot | None = None
        # the lane lights of one signal state: (that state, lights); the agents' layout per domain ("v", "p"):
        # (SUMO's subscribed ids, ours among them, their static rows)
        self._lights_cache: tuple[dict[str, str], dict[str, TrafficLight]] | None = None
        self._layouts: dict[str, tuple[tuple, list, list]] = {}
        self._tls_state: dict[str, str] = {}
        self._ego_lane = ""
        self._ran_red = False
        self._collided = False
        self._start_time_s = 0.0
        self._sim_time_s = 0.0
        self._ego_default_modes = (31, 1621)
        self._reroute_pending = False
        # the scripted step-out: this seed's draw, where the pedestrian waits, and what was measured at the onset
        self._step_out_draw: dict[str, float] | None = None
        self._flow_rates: tuple[float, ...] | None = None  # each flow's rate this episode, where some are drawn
        self._step_out_xy: np.ndarray | None = None
        self._step_out_goal_xy: np.ndarray | None = None
        self._step_out_walked_m = 0.0
        self._step_out_onset: dict[str, float] | None = None

    def set_traffic_enabled(self, enabled: bool) -> None:
        """Off: the next `reset` runs as usual (warm-up with traffic, ego insertion: the same start time,
        so the same signal phases, as a reactive episode of this seed), then removes every other road
        user and sets SUMO's demand scale to 0, so that none is ever inserted again."""
        self._traffic = bool(enabled)

    def _sumo_args(self, seed: int) -> list[str]:
        p = self.params
        routes = [str(self._routes_file)]
        if p.random_trips is not None:
            end_s = p.warmup_s + self.spec.duration_s + p.ego_insert_timeout_s + 10.0
            routes.append(str(random_trips_file(p, self._net, seed, end_s)))
            if p.random_trips.pedestrian_period_s > 0.0:
                routes.append(str(random_walks_file(p, self._net, seed, end_s)))
        return [
            "sumo",
            "-n", str(self._net.net_file),
            "-r", ",".join(routes),
            "--step-length", f"{self.sim_dt_s:.6g}",
            "--seed", str(seed),
            "--begin", "0",
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--error-log", str(self._workdir / "sumo-errors.log"),
            "--collision.action", "warn",
            "--collision.check-junctions", "true",
            "--collision.mingap-factor", "0",
            "--time-to-teleport", f"{p.time_to_teleport_s:.6g}",
            "--max-num-vehicles", str(p.max_vehicles),
            "--default.carfollowmodel", "Krauss",
            "--lanechange.duration", "2",  # continuous lane changes (SUMO's default is a sideways jump)
        ]

    def reset(self, seed: int) -> None:
        global _owner
        seed = int(seed) % (2**31 - 1)
        self._release()
        self._reset_episode_state()
        self._use_start(self.params.start_index(seed))
        self._ensure_workdir()
        if self.params.draws_flow_rates:  # this seed's own rates
            write_routes_file(self.params, self._routes_file, self._lane_length_m, seed)
            self._flow_rates = self.params.flow_rates_per_hour(seed)
        ls = libsumo()
        with self._sumo_call("reset"):
            try:
                args = self._sumo_args(seed)
            except DemandError as err:
                raise SimulatorError(str(err)) from err
            if ls.simulation.isLoaded():
                ls.close()  # libsumo is a singleton: one simulation per process
            self._token = object()
            _owner = self._token
            ls.start(args)
            if self.params.randomize_signal_offsets:
                self._randomize_signals(seed)
            for _ in range(int(round(self.params.warmup_s / self.sim_dt_s))):
                ls.simulationStep()
            self._insert_ego()
            self._prepare_step_out(seed)
            self._subscribe_tls()
            self._start_time_s = self._sim_time_s = ls.simulation.getTime()

    def _randomize_signals(self, seed: int) -> None:
        """Start every light at a point of its cycle drawn from the seed (else all episodes meet one phase)."""
        ls = libsumo()
        rng = np.random.default_rng([seed, 7919])
        for tls in self._tls_ids:
            program = ls.trafficlight.getProgram(tls)
            logics = [l for l in ls.trafficlight.getAllProgramLogics(tls) if l.programID == program]
            if not logics or not logics[0].phases:
                continue
            durations = [float(ph.duration) for ph in logics[0].phases]
            offset = float(rng.uniform(0.0, sum(durations)))
            for k, d in enumerate(durations):
                if offset < d:
                    ls.trafficlight.setPhase(tls, k)
                    ls.trafficlight.setPhaseDuration(tls, max(self.sim_dt_s, d - offset))
                    break
                offset -= d

    def _insert_ego(self) -> None:
        ls, p, start = libsumo(), self.params, self._start
        ls.vehicle.add(EGO_ID, ego_route_id(self._start_index), typeID=EGO_TYPE, departLane=str(start.depart_lane),
                       departPos=f"{start.depart_pos_m:.3f}", departSpeed=f"{start.depart_speed_mps:.3f}")
        for _ in range(max(1, int(math.ceil(p.ego_insert_timeout_s / self.sim_dt_s)))):
            ls.simulationStep()
            if EGO_ID in ls.simulation.getDepartedIDList():
                break
        else:
            raise SimulatorError(
                f"SUMO could not insert the ego on '{start.route[0]}' lane {start.depart_lane} at "
                f"{start.depart_pos_m} m within {p.ego_insert_timeout_s} s (traffic in the way)"
            )
        if not self._traffic:
            self._remove_traffic()
        self._ego_default_modes = (ls.vehicle.getSpeedMode(EGO_ID), ls.vehicle.getLaneChangeMode(EGO_ID))
        ls.vehicle.setSpeedMode(EGO_ID, 0)
        ls.vehicle.setLaneChangeMode(EGO_ID, 0)
        ls.vehicle.subscribe(EGO_ID, [ls.VAR_POSITION, ls.VAR_ANGLE, ls.VAR_SPEED, ls.VAR_ACCELERATION,
                                      ls.VAR_LANE_ID, ls.VAR_ROAD_ID])
        # every vehicle already in, in SUMO's (sorted, deterministic) order
        for vid in ls.vehicle.getIDList():
            if vid != EGO_ID:
                self._track(vid, person=False)
        for pid in ls.person.getIDList():
            self._track(pid, person=True)
        self._sync_from_sumo(initial=True)

    def _remove_traffic(self) -> None:
        """Everyone but the ego leaves, now and for good (before any of them is subscribed to)."""
        ls = libsumo()
        ls.simulation.setScale(0.0)  # flows emit no more vehicles
        ls.simulation.clearPending()  # none waiting for insertion is inserted
        self._remove_vehicles(ls.vehicle.getLoadedIDList())  # running, and loaded ahead of departure
        for pid in ls.person.getIDList():
            ls.person.remove(pid)

    def _remove_vehicles(self, ids) -> None:
        ls = libsumo()
        for vid in sorted(set(ids) - {EGO_ID}):
            ls.vehicle.remove(vid)

    def _keep_traffic_out(self) -> None:
        """After each step without traffic: route files are read ahead in chunks, which setScale does not
        thin, so whatever SUMO loaded in this step goes before it departs (or just after, when a vehicle
        is loaded and inserted in the same step: it was never moved, and insertion keeps clear of the ego)."""
        ls = libsumo()
        self._remove_vehicles(ls.simulation.getLoadedIDList() + ls.simulation.getDepartedIDList())
        for pid in ls.simulation.getDepartedPersonIDList():
            ls.person.remove(pid)

    def _track(self, sumo_id: str, person: bool) -> None:
        """Give a newly seen road user its int id, read its static attributes, subscribe to its pose."""
        ls = libsumo()
        static = self._persons if person else self._vehicles
        if sumo_id in static:
            return
        domain = ls.person if person else ls.vehicle
        agent_id = len(self._agent_ids)
        self._agent_ids[("p:" if person else "v:") + sumo_id] = agent_id
        if person:
            cls = AgentClass.PEDESTRIAN
        elif domain.getTypeID(sumo_id).startswith((PARKED_PREFIX, QUEUED_PREFIX)):
            cls = AgentClass.STATIC  # standing for good (`params.parked_vehicles`, `params.red_light_queues`)
        else:
            cls = _CLASS_OF_VCLASS.get(domain.getVehicleClass(sumo_id), AgentClass.VEHICLE)
        static[sumo_id] = (agent_id, int(cls), domain.getLength(sumo_id), domain.getWidth(sumo_id))
        domain.subscribe(sumo_id, [ls.VAR_POSITION, ls.VAR_ANGLE, ls.VAR_SPEED])

    def _subscribe_tls(self) -> None:
        ls = libsumo()
        for tls in self._tls_ids:
            ls.trafficlight.subscribe(tls, [ls.TL_RED_YELLOW_GREEN_STATE])
        self._tls_state = self._read_tls()

    def _read_tls(self) -> dict[str, str]:
        ls = libsumo()
        out = {}
        for tls in self._tls_ids:
            res = ls.trafficlight.getSubscriptionResults(tls)
            out[tls] = res.get(ls.TL_RED_YELLOW_GREEN_STATE, "") if res else ls.trafficlight.getRedYellowGreenState(tls)
        return out

    def _ego_sub(self) -> dict:
        ls = libsumo()
        res = ls.vehicle.getSubscriptionResults(EGO_ID)
        if not res:
            raise SimulatorError("the ego is no longer in the SUMO simulation (removed, teleported or arrived)")
        return res

    def _sync_from_sumo(self, initial: bool = False) -> None:
        """Take the ego's state from SUMO (after insertion and while the autopilot drives)."""
        ls, p = libsumo(), self.params
        res = self._ego_sub()
        (xf, yf), angle = res[ls.VAR_POSITION], res[ls.VAR_ANGLE]
        if xf < _INVALID_POS or yf < _INVALID_POS:
            raise SimulatorError("SUMO reports no position for the ego (it is not on the road)")
        yaw = float(convert.sumo_angle_to_yaw(angle))
        x, y = convert.front_to_centre(xf, yf, yaw, p.ego_length_m)
        speed = float(res[ls.VAR_SPEED])
        if initial or self._state is None:
            accel, yaw_rate = 0.0, 0.0
        else:
            accel = float(res[ls.VAR_ACCELERATION])
            yaw_rate = float(math.remainder(yaw - self._state.yaw_rad, 2 * math.pi)) / self.sim_dt_s
        self._state = BicycleState(float(x), float(y), yaw, speed, accel, yaw_rate)
        self._ego_lane = res[ls.VAR_LANE_ID]

    # --------------------------------------------------------------------------------- ticks

    def set_ego_control(self, acceleration_mps2: float, steering_rad: float) -> None:
        a, s = float(acceleration_mps2), float(steering_rad)
        if not (math.isfinite(a) and math.isfinite(s)):
            raise ValueError(f"ego control must be finite, got acceleration {a}, steering {s}")
        if abs(s) >= 0.5 * math.pi:
            raise ValueError(f"steering must be within (-pi/2, pi/2), got {s}")
        self._control = (a, s)

    def tick(self) -> None:
        self._require_episode()
        ls = libsumo()
        with self._sumo_call("tick"):
            prev_lane, prev_tls = self._ego_lane, self._tls_state
            if not self._autopilot:
                self._state = bicycle_step(self._state, *self._control, self.sim_dt_s, self.ego_wheelbase_m,
                                           self.params.ego_max_speed_mps, self.ego_centre_slips)
                box = np.array([self._state.x_m, self._state.y_m, self._state.yaw_rad, self.params.ego_length_m,
                                self.params.ego_width_m])
                xf, yf, angle = convert.box_to_sumo(box)
                ls.vehicle.moveToXY(EGO_ID, "", -1, xf, yf, angle, keepRoute=2)
            ls.simulationStep()
            self._sim_time_s = ls.simulation.getTime()
            self._agents_cache = None
            if self._traffic:
                for vid in ls.simulation.getDepartedIDList():
                    if vid != EGO_ID:
                        self._track(vid, person=False)
                for pid in ls.simulation.getDepartedPersonIDList():
                    self._track(pid, person=True)
            else:
                self._keep_traffic_out()
            if self._autopilot:
                if self._reroute_pending:
                    self._reroute_pending = False
                    self._reroute_to_destination()
                    self._hold_at_route_end()
                self._sync_from_sumo()
            else:
                self._ego_lane = self._ego_sub()[ls.VAR_LANE_ID]
            self._maybe_step_out()
            self._collided = any(EGO_ID in (c.collider, c.victim) for c in ls.simulation.getCollisions())
            self._ran_red = self._crossed_on_red(prev_lane, self._ego_lane, prev_tls)
            self._tls_state = self._read_tls()

    def _prepare_step_out(self, seed: int) -> None:
        """Draw the seed's step-out and find where its pedestrian waits (the start of its sidewalk stage)."""
        event = self.params.step_out
        if event is None:
            return
        self._step_out_draw = event.draw(seed)
        ls = libsumo()
        self._step_out_xy = np.array(ls.simulation.convert2D(event.from_edge, event.depart_pos_m, 0))
        self._step_out_goal_xy = np.array(ls.simulation.convert2D(event.to_edge, event.arrival_pos_m, 0))

    def _maybe_step_out(self) -> None:
        """Start the step-out when the ego's time to reach the waiting pedestrian falls to the drawn value,
        then walk the pedestrian straight to its goal (the start of `to_edge`'s sidewalk stage) at the drawn
        speed, placed by the backend every tick (SUMO's own pedestrian model would stop at the kerb for an
        approaching car: this one does not). Not in a replayed episode (traffic off): there the log plays it."""
        if self._step_out_draw is None or not self._traffic:
            return
        if self._step_out_onset is not None:
            self._walk_step_out()
            return
        s = self._state
        front = np.array([s.x_m, s.y_m]) + 0.5 * self.params.ego_length_m * np.array([math.cos(s.yaw_rad),
                                                                                    math.sin(s.yaw_rad)])
        distance = float(np.linalg.norm(self._step_out_xy - front))
        if s.speed_mps <= 0.1 or distance / s.speed_mps > self._step_out_draw["time_to_ego_s"]:
            return
        ls, event = libsumo(), self.params.step_out
        ls.person.add(STEP_OUT_ID, event.from_edge, event.depart_pos_m, depart=-3, typeID=STEP_OUT_TYPE)
        ls.person.appendWaitingStage(STEP_OUT_ID, FOREVER_S)  # stands, but where the backend puts it
        self._step_out_walked_m = 0.0
        self._step_out_onset = {"onset_at_s": self._sim_time_s - self._start_time_s,
                                "distance_at_onset_m": distance, "ego_speed_at_onset_mps": float(s.speed_mps)}

    def _walk_step_out(self) -> None:
        ls = libsumo()
        if STEP_OUT_ID not in self._persons:  # enters the simulation at the step after its onset
            return
        way = self._step_out_goal_xy - self._step_out_xy
        length = float(np.linalg.norm(way))
        self._step_out_walked_m = min(length, self._step_out_walked_m + self._step_out_draw["walking_speed_mps"]
                                      * self.sim_dt_s)
        x, y = self._step_out_xy + way * (self._step_out_walked_m / length)
        angle = float(convert.yaw_to_sumo_angle(math.atan2(way[1], way[0])))
        ls.person.moveToXY(STEP_OUT_ID, "", float(x), float(y), angle, keepRoute=2)

    def _crossed_on_red(self, prev_lane: str, lane: str, tls_state: dict[str, str]) -> bool:
        if lane == prev_lane or prev_lane not in self._signal_links_from:
            return False
        used = [l for l in self._signal_links_from[prev_lane] if lane in l.via or lane == l.to_lane]
        if not used:
            info = self._index.lanes.get(lane)
            if info is None or info.edge_id == self._index.lanes[prev_lane].edge_id:
                return False  # off the road, or a lane change before the stop line
            # mapped onto a neighbouring internal lane: judge by the link the route takes
            used = self._lane_light_links[prev_lane]
        states = [tls_state.get(l.tls_id, "")[l.link_index : l.link_index + 1] for l in used]
        return all(s in _RED_FOR_VIOLATION and s != "" for s in states)

    # ------------------------------------------------------------------------------ getters

    def ego_state(self) -> EgoState:
        self._require_episode()
        s = self._state
        return EgoState(s.x_m, s.y_m, s.yaw_rad, s.speed_mps, s.acceleration_mps2, s.yaw_rate_radps,
                        self.params.ego_length_m, self.params.ego_width_m)

    def agents(self) -> AgentsSnapshot:
        self._require_episode()
        if self._agents_cache is not None:
            return self._agents_cache
        ls = libsumo()
        pos_key, angle_key, speed_key = ls.VAR_POSITION, ls.VAR_ANGLE, ls.VAR_SPEED
        static_rows: list[tuple[int, int, float, float]] = []
        dynamic_rows: list[tuple[float, float, float, float]] = []
        with self._sumo_call("agents"):
            for static, domain, kind in ((self._vehicles, ls.vehicle, "v"), (self._persons, ls.person, "p")):
                if not static:
                    continue
                results = domain.getAllSubscriptionResults()
                ids, rows = self._tracked_layout(kind, results, static, pos_key)
                static_rows += rows
                dynamic_rows += [(*r[pos_key], r[angle_key], r[speed_key]) for r in map(results.__getitem__, ids)]
        if not static_rows:
            self._agents_cache = AgentsSnapshot.empty()
            return self._agents_cache
        st = np.array(static_rows, dtype=np.float64)
        dy = np.array(dynamic_rows, dtype=np.float64)
        on_road = (dy[:, 0] >= _INVALID_POS) & (dy[:, 1] >= _INVALID_POS)  # off it while teleporting
        if not on_road.all():
            st, dy = st[on_road], dy[on_road]
            if not len(st):
                self._agents_cache = AgentsSnapshot.empty()
                return self._agents_cache
        order = np.argsort(st[:, 0], kind="stable")
        st, dy = st[order], dy[order]
        boxes = convert.sumo_to_box(dy[:, 0], dy[:, 1], dy[:, 2], st[:, 2], st[:, 3])
        velocities = convert.sumo_velocity(dy[:, 3], dy[:, 2])
        self._agents_cache = AgentsSnapshot(st[:, 0].astype(np.int64), st[:, 1].astype(np.int64), boxes, velocities)
        return self._agents_cache

    def _tracked_layout(self, kind: str, results: dict, static: dict, pos_key: int) -> tuple[list, list]:
        """The subscribed road users of one domain that are ours (not the ego), in the order SUMO lists them,
        and their static rows; rebuilt only when SUMO's list of subscribed ids changes (a departure or
        an arrival), not at every tick."""
        keys = tuple(results)
        cached = self._layouts.get(kind)
        if cached is not None and cached[0] == keys:
            return cached[1], cached[2]
        ids = [sid for sid in keys if sid in static and pos_key in results[sid]]
        layout = (keys, ids, [static[sid] for sid in ids])
        self._layouts[kind] = layout
        return layout[1], layout[2]

    def static_map(self) -> StaticMap:
        return self._index.static_map()

    def scenario_parameters(self) -> dict:
        """Which of the scenario's ego starts this episode drew, when it has several; every flow's rate, when
        some are drawn per seed; the step-out's draw and, once it started, when, how far from the ego and at
        what ego speed (None before, and in replays)."""
        out: dict = {}
        if len(self._starts) > 1:
            out.update(ego_start=self._start_index, ego_route=list(self._start.route))
        if self._flow_rates is not None:
            out["flow_vehicles_per_hour"] = [round(r, 3) for r in self._flow_rates]
        if self._step_out_draw is not None:
            out.update(self._step_out_draw)
            out.update(self._step_out_onset or dict.fromkeys(STEP_OUT_ONSET_FIELDS))
        return out

    def route(self) -> Route:
        return self._route

    def route_lanes(self) -> tuple[str, ...]:
        """Lane ids along the route (per edge the entry lane, the exit lane if it differs, the internal lanes)."""
        out: list[str] = []
        c = self._route_choice
        for i, (entry, exit_lane) in enumerate(zip(c.entry_lanes, c.exit_lanes)):
            out.extend([entry] if entry == exit_lane else [entry, exit_lane])
            if i < len(c.links):
                out.extend(c.links[i].via)
        return tuple(out)

    def traffic_lights(self) -> dict[str, TrafficLight]:
        """Per signalised lane: internal lanes carry the state of their own link; an incoming lane the
        state of its link onto the ego's route where it has one, else its most permissive link's."""
        self._require_episode()
        if self._lights_cache is not None and self._lights_cache[0] == self._tls_state:
            return dict(self._lights_cache[1])  # the signals have not changed since they were mapped
        per_tls = {tls: [_SIGNAL.get(ch, TrafficLight.NONE) for ch in state] for tls, state in self._tls_state.items()}

        def light(link: Link) -> TrafficLight:
            states = per_tls.get(link.tls_id, ())
            return states[link.link_index] if 0 <= link.link_index < len(states) else TrafficLight.NONE

        out: dict[str, TrafficLight] = {}
        for link in self._signal_links:
            value = light(link)
            for via in link.via:
                out[via] = value
        for lane, links in self._lane_light_links.items():
            out[lane] = max((light(l) for l in links), key=_PERMISSIVENESS.__getitem__)
        self._lights_cache = (self._tls_state, out)
        return dict(out)

    def simulator_collision(self) -> bool:
        return self._collided

    def ego_ran_red_light(self) -> bool:
        return self._ran_red

    @property
    def time_s(self) -> float:
        """Seconds since the ego was inserted (the episode's start)."""
        return self._sim_time_s - self._start_time_s

    @property
    def ego_lane_id(self) -> str:
        """SUMO's lane of the ego after the last tick ('' when off the road)."""
        return self._ego_lane

    def sumo_id_of(self, agent_id: int) -> str:
        """The SUMO vehicle/person id behind an agent id (for debugging and recordings)."""
        for key, value in self._agent_ids.items():
            if value == agent_id:
                return key[2:]
        raise KeyError(agent_id)

    # ---------------------------------------------------------------------------- autopilot

    @property
    def autopilot(self) -> bool:
        return self._autopilot

    def set_ego_autopilot(self, enabled: bool) -> None:
        """Every `reset` starts under manual control; before the first reset there is no ego and
        the call does nothing (the harness may attach the expert before resetting the env)."""
        enabled = bool(enabled)
        if self._state is None and self._token is None:
            return
        self._require_episode()
        if enabled == self._autopilot:
            return
        ls = libsumo()
        with self._sumo_call("set_ego_autopilot"):
            if enabled:
                self._restore_ego_route()
                speed_mode, lane_change_mode = self._ego_default_modes
                ls.vehicle.setSpeedMode(EGO_ID, speed_mode)
                ls.vehicle.setLaneChangeMode(EGO_ID, lane_change_mode)
                ls.vehicle.setSpeed(EGO_ID, -1.0)  # hand the speed back to the car-following model
                self._hold_at_route_end()
            else:
                ls.vehicle.setSpeedMode(EGO_ID, 0)
                ls.vehicle.setLaneChangeMode(EGO_ID, 0)
                self._sync_from_sumo()
        self._autopilot = enabled

    def _restore_ego_route(self) -> None:
        """Give SUMO a route to drive: moveToXY(keepRoute=2) cuts the ego's route down to the edge it
        was mapped to whenever that edge is not on the route (and off the road it has no lane)."""
        ls = libsumo()
        route = tuple(self._start.route)
        current = tuple(ls.vehicle.getRoute(EGO_ID))
        if current == route:
            return
        road, lane = ls.vehicle.getRoadID(EGO_ID), ls.vehicle.getLaneID(EGO_ID)
        if not lane:
            # off the road: snap onto the nearest lane at the next step, then route to the destination
            s = self._state
            xf, yf, angle = convert.box_to_sumo(np.array([s.x_m, s.y_m, s.yaw_rad, self.params.ego_length_m,
                                                          self.params.ego_width_m]))
            ls.vehicle.moveToXY(EGO_ID, "", -1, xf, yf, angle, keepRoute=0)
            self._reroute_pending = True
        elif road in route:
            ls.vehicle.setRoute(EGO_ID, list(route[route.index(road):]))
        elif road.startswith(":"):
            # inside a junction: the route from the edge the ego is heading for
            for k, edge_id in enumerate(route[:-1]):
                links = [l for lane_id in self._index.edge_lanes[edge_id] for l in self._index.links_from[lane_id]]
                if any(lane in l.via for l in links):
                    with contextlib.suppress(*_sumo_errors()):
                        ls.vehicle.setRoute(EGO_ID, list(route[k + 1:]))
                    return
        else:
            self._reroute_to_destination()

    def _reroute_to_destination(self) -> None:
        """Off the planned route: let SUMO find the way from here to the route's last edge."""
        ls = libsumo()
        with contextlib.suppress(*_sumo_errors()):
            ls.vehicle.changeTarget(EGO_ID, self._start.route[-1])

    def _hold_at_route_end(self) -> None:
        """A stop at the end of the route keeps an autopilot ego in the simulation after it arrives."""
        ls = libsumo()
        last = self._start.route[-1]
        lane = self._route_choice.entry_lanes[-1]
        length = float(ls.lane.getLength(lane))
        with contextlib.suppress(*_sumo_errors()):
            ls.vehicle.setStop(EGO_ID, last, pos=max(0.0, length - 1.0), laneIndex=self._index.lanes[lane].index,
                               duration=1e7)

    # ----------------------------------------------------------------------------- plumbing

    def _require_episode(self) -> None:
        if self._token is None or self._state is None:
            raise RuntimeError("SumoBackend: call reset(seed) first")
        if _owner is not self._token:
            raise SimulatorError("the libsumo simulation of this backend was closed or taken over by another one")

    @contextlib.contextmanager
    def _sumo_call(self, what: str):
        try:
            yield
        except _sumo_errors() as err:
            raise SimulatorError(f"SUMO failed in {what} ({type(err).__name__}): {err}") from err

    def _release(self) -> None:
        global _owner
        if self._token is not None and _owner is self._token:
            ls = libsumo()
            with contextlib.suppress(*_sumo_errors()):
                if ls.simulation.isLoaded():
                    ls.close()
            _owner = None
        self._token = None

    def close(self) -> None:
        self._release()
        self._state = None
        if self._finalizer is not None:
            self._finalizer()
