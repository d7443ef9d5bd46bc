"""Pedestrians and cyclists from SUMO on the urban street (`urban_crossing`), against real libsumo: their
classes in the scene and the observation, jaywalking, and a pedestrian collision scored by the VRU rules."""

import numpy as np
import pytest

from envs.observation import AGENT_FEATURES
from envs.scene import AgentClass
from scenarios.catalog import get_scenario
from scenarios.spec import ScenarioSpec

pytest.importorskip("gymnasium")

CLASS_COLUMN = AGENT_FEATURES.index("class_id")


def street(duration_s=20.0, **params) -> ScenarioSpec:
    base = dict(network="urban_crossing", ego_route=["W_Z", "Z_J", "J_E"], ego_depart_lane=2, warmup_s=20.0)
    return ScenarioSpec(name="street", family="sumo-crossing", simulator="sumo", duration_s=duration_s,
                        params={**base, **params}, source="<test>")


def zebra_walkers(persons_per_hour):
    """Pedestrians over the zebra at Z (x = 0) both ways, from 15 m beside it on the sidewalks."""
    return [dict(from_edge="W_Z", depart_pos_m=225.0, to_edge="Z_W", arrival_pos_m=15.0, persons_per_hour=persons_per_hour),
            dict(from_edge="Z_W", depart_pos_m=15.0, to_edge="W_Z", arrival_pos_m=225.0, persons_per_hour=persons_per_hour)]


def test_pedestrians_and_cyclists_are_agents_of_their_class():
    from envs.env import ClosedLoopEnv
    from envs.sumo.backend import libsumo

    env = ClosedLoopEnv(get_scenario("sumo-crossing"))
    try:
        obs, _ = env.reset(seed=0)
        backend = env.unwrapped.backend
        seen = {AgentClass.PEDESTRIAN: 0, AgentClass.CYCLIST: 0}
        for _ in range(10):
            a = backend.agents()
            ls = libsumo()
            for agent_id, cls, box in zip(a.ids, a.classes, a.boxes):
                sumo_id = backend.sumo_id_of(int(agent_id))
                if sumo_id in ls.person.getIDList():
                    assert cls == AgentClass.PEDESTRIAN
                    assert box[3] == pytest.approx(ls.person.getLength(sumo_id))
                    seen[AgentClass.PEDESTRIAN] += 1
                else:
                    want = AgentClass.CYCLIST if ls.vehicle.getVehicleClass(sumo_id) == "bicycle" else AgentClass.VEHICLE
                    assert cls == want, sumo_id
                    seen[AgentClass.CYCLIST] += int(cls == AgentClass.CYCLIST)
            # the observation carries the class of every agent in range
            valid = obs["agents_mask"].astype(bool)
            classes = set(obs["agents"][valid, CLASS_COLUMN].astype(int).tolist())
            assert classes <= {int(c) for c in AgentClass}
            obs, *_ = env.step(np.zeros((6, 2), np.float32) + obs["ego_status"][0] * np.arange(1, 7)[:, None] * [0.5, 0.0])
        assert seen[AgentClass.PEDESTRIAN] > 0 and seen[AgentClass.CYCLIST] > 0, seen
    finally:
        env.close()


def test_a_pedestrian_collision_is_at_fault_by_the_vru_rule_and_halves_the_driving_score():
    """Constant velocity drives over a busy zebra: the episode ends at the collision with a pedestrian.
    The ego was moving and ran into a pedestrian standing on the zebra (or walking into its front): at fault
    (nuPlan's STOPPED_TRACK / ACTIVE_FRONT), the VRU group has no allowance (multiplier 0), and the
    CARLA-style driving score is the route completion times 0.5."""
    from envs.env import ClosedLoopEnv
    from eval.metrics.closed_loop.collisions import CollisionType, NoAtFaultCollisions
    from eval.metrics.closed_loop.score import score_episode
    from eval.policies.baselines import ConstantVelocityPolicy
    from eval.rollout import rollout

    spec = street(ego_depart_pos_m=170.0, ego_depart_speed_mps=8.0, pedestrian_flows=zebra_walkers(1200.0))
    env = ClosedLoopEnv(spec)
    try:
        result = rollout(env, ConstantVelocityPolicy(), seed=0)
    finally:
        env.close()
    assert result.end_reason == "collision", result.error
    collisions = NoAtFaultCollisions().compute(result.log)
    assert len(collisions.events) == 1
    event = collisions.events[0]
    assert event.agent_class == AgentClass.PEDESTRIAN and event.at_fault
    assert event.collision_type in (CollisionType.STOPPED_TRACK, CollisionType.ACTIVE_FRONT)
    assert result.log.ego_speed_mps[event.tick] > 5.0
    assert collisions.num_at_fault_vru == 1 and collisions.num_at_fault_vehicle == 0
    assert collisions.no_at_fault_collision == 0.0
    # where: on the zebra, across the street at x = 0 (4 m wide)
    assert abs(result.log.ego_boxes[event.tick, 0] + 0.5 * result.log.ego_boxes[event.tick, 3]) < 6.0
    score = score_episode(result.log, expert_progress_m=None)
    assert score.red_light_violations == 0.0
    assert score.driving_score == pytest.approx(score.route_completion * 0.5, rel=1e-12)
    assert score.episode_score == 0.0
    assert score.collisions_at_fault == score.collisions_at_fault_vru == 1.0


def _crossing_entries_on_red(jaywalk_probability: float) -> tuple[int, int]:
    """(pedestrians entering one of J's signalised crossings, of them on red) over 40 s of SUMO's own
    driver, pedestrians walking along the south sidewalk over the side street."""
    from envs.sumo.backend import SumoBackend, libsumo

    walkers = [dict(from_edge="Z_J", depart_pos_m=125.0, to_edge="J_E", arrival_pos_m=30.0, persons_per_hour=1800.0)]
    b = SumoBackend(street(duration_s=40.0, ego_depart_pos_m=100.0, pedestrian_flows=walkers,
                           jaywalk_probability=jaywalk_probability))
    try:
        b.reset(3)
        b.set_ego_autopilot(True)
        ls = libsumo()
        signal_of = {}  # crossing edge -> its index in J's signal state
        for index, links in enumerate(ls.trafficlight.getControlledLinks("J")):
            for lanes in links:
                for lane in lanes:
                    if lane.startswith(":J_c"):
                        signal_of[lane.rsplit("_", 1)[0]] = index
        entered, on_red = set(), 0
        for _ in range(400):
            state = ls.trafficlight.getRedYellowGreenState("J")  # as the pedestrians decide in this step
            b.tick()
            for pid in ls.person.getIDList():
                edge = ls.person.getRoadID(pid)
                if edge in signal_of and (pid, edge) not in entered:
                    entered.add((pid, edge))
                    on_red += state[signal_of[edge]] in "rR"
        return len(entered), on_red
    finally:
        b.close()


def test_jaywalkers_cross_on_red_and_law_abiding_pedestrians_do_not():
    entered, on_red = _crossing_entries_on_red(0.0)
    assert entered > 0 and on_red == 0
    entered, on_red = _crossing_entries_on_red(1.0)
    assert on_red > 0


def test_pedestrian_demand_in_the_routes_file():
    from envs.sumo.demand import routes_xml
    from scenarios.sumo_params import SumoParams

    law_abiding = SumoParams.from_spec(street(pedestrian_flows=zebra_walkers(360.0)))
    xml = routes_xml(law_abiding)
    assert xml.count("<personFlow ") == 2 and 'period="exp(0.1)"' in xml
    assert '<walk from="W_Z" to="Z_W" arrivalPos="15.000"/>' in xml and "jmIgnoreFoeProb" not in xml
    jaywalking = SumoParams.from_spec(street(pedestrian_flows=zebra_walkers(360.0), jaywalk_probability=0.25))
    assert 'jmIgnoreFoeProb="0.25"' in routes_xml(jaywalking)
    assert "personFlow" not in routes_xml(SumoParams.from_spec(street()))
