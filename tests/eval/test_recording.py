"""`eval.recording`: episodes written as rerun .rrd files and read back with the SDK."""

from __future__ import annotations

import io

import dataclasses

import numpy as np
import pytest
import shapely
from rerun.chunk import RrdReader

from envs.episode_log import EpisodeLog
from envs.scene import AgentClass, MapElementType, MapPolyline, StaticMap
from envs.trajectory import PLAN_STEPS, PREDICTION_MODES, PREDICTION_STEPS, AgentPredictions, PlannedTrajectory
from eval import recording
from eval.recording import RecordingError, ViewerUnavailableError, read_back_summary, record_episode, view


def synthetic_log(ticks: int = 20, agents: int = 1, collide_at: int | None = 10, ego_yaw: float = 0.0) -> EpisodeLog:
    """Ego drives +x at 5 m/s from the origin; agent 7 sits still where the ego reaches it at `collide_at`."""
    dt = 0.1
    t = np.arange(ticks) * dt
    ego = np.zeros((ticks, 5))
    ego[:, 0], ego[:, 2], ego[:, 3], ego[:, 4] = 5.0 * t, ego_yaw, 4.5, 2.0
    boxes = np.zeros((ticks, agents, 5))
    if agents:
        hit_x = 5.0 * collide_at * dt + 4.0 if collide_at is not None else 500.0  # ego front touches at collide_at
        boxes[:, 0] = [hit_x, 0.0, 0.0, 4.0, 2.0]
    valid = np.ones((ticks, agents), bool)
    return EpisodeLog(
        dt_s=dt, time_s=t, ego_boxes=ego, ego_speed_mps=np.full(ticks, 5.0), ego_acceleration_mps2=np.zeros(ticks),
        ego_yaw_rate_radps=np.zeros(ticks), ego_lane_heading_rad=np.zeros(ticks),
        ego_in_multiple_lanes=np.zeros(ticks, bool), speed_limit_mps=np.full(ticks, 13.9),
        route_progress_m=5.0 * t, route_length_m=100.0, agent_ids=np.arange(7, 7 + agents, dtype=np.int64),
        agent_classes=np.full(agents, int(AgentClass.VEHICLE), np.int64), agent_boxes=boxes,
        agent_velocities_xy_mps=np.zeros((ticks, agents, 2)), agent_valid=valid,
        simulator_collision=np.zeros(ticks, bool), ran_red_light=np.zeros(ticks, bool),
        drivable_area=shapely.box(-10, -5, 110, 5),
    )


def synthetic_map() -> StaticMap:
    lines = (
        MapPolyline(MapElementType.CENTERLINE, np.array([[-10.0, 0.0], [110.0, 0.0]]), "c0", 4.0, 13.9),
        MapPolyline(MapElementType.BOUNDARY, np.array([[-10.0, 5.0], [110.0, 5.0]]), "b0"),
        MapPolyline(MapElementType.BOUNDARY, np.array([[-10.0, -5.0], [110.0, -5.0]]), "b1"),
    )
    return StaticMap(lines, shapely.box(-10, -5, 110, 5))


def column(path, entity: str, component: str) -> list:
    """Values of one component of one entity, rows in time order."""
    rows = []
    for chunk in RrdReader(path).stream():
        batch = chunk.to_record_batch()
        if chunk.entity_path == "/" + entity and component in batch.schema.names:
            times = batch.column("time").to_pylist() if "time" in batch.schema.names else [0] * batch.num_rows
            rows += zip(times, batch.column(component).to_pylist())
    return [value for _, value in sorted(rows, key=lambda r: r[0])]


# ------------------------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def expert_episode():
    from envs.env import ClosedLoopEnv
    from eval.policies import make_policy
    from eval.rollout import rollout
    from scenarios.catalog import get_scenario

    spec = dataclasses.replace(get_scenario("merge"), duration_s=2.0)
    env = ClosedLoopEnv(spec)
    try:
        result = rollout(env, make_policy("expert"), seed=0, keep_plans=True)
        assert result.end_reason != "error", result.error
        yield spec, result, env.unwrapped.backend.static_map()
    finally:
        env.close()


def test_expert_episode_reads_back_with_every_tick(expert_episode, tmp_path):
    spec, result, static_map = expert_episode
    log = result.log
    times = recording.plan_times_for(log, len(result.plans), spec.ticks_per_plan)
    path = tmp_path / "runs" / "merge-0.rrd"  # the folder does not exist yet
    assert record_episode(path, log, static_map, result.plans, times, title="merge expert 0") == path

    assert path.stat().st_size > 0
    assert [p.name for p in path.parent.iterdir()] == ["merge-0.rrd"]  # no temp file left behind
    s = read_back_summary(path)
    assert s["application_id"] == "sparsead"
    assert s["num_frames"] == log.num_ticks
    assert s["time_range_s"] == pytest.approx((log.time_s[0], log.time_s[-1]))
    e = s["entities"]
    for name in ("world/ego", "world/agents", "metrics/speed/ego_mps", "metrics/accel/lon_mps2", "metrics/jerk_mps3",
                 "metrics/yaw_rate_radps", "metrics/route_progress_m", "metrics/safety/nearest_gap_m",
                 "metrics/safety/ttc_s", "metrics/safety/collision"):
        assert e[name]["frames"] == log.num_ticks, name
    assert e["world/plan"]["frames"] == len(result.plans) > 0
    assert e["world/map/centerline"]["static"] and e["world/map/drivable_area"]["static"]
    assert "Boxes3D:quaternions" in e["world/agents"]["components"]
    # Agent boxes per tick as in the log, labelled with the agents' ids.
    labels = column(path, "world/agents", "Boxes3D:labels")
    assert [len(row) for row in labels] == log.agent_valid.sum(axis=1).tolist()
    assert set(sum(labels, [])) == {str(i) for i in log.agent_ids[log.agent_valid.any(axis=0)]}
    assert "world/collisions" not in e and s["events"] == []
    # The bird's-eye view, one JPEG per planning step, decodes to the renderer's picture size.
    assert e["bev"]["frames"] == len(result.plans)
    blobs = column(path, "bev", "EncodedImage:blob")
    assert len(blobs) == len(result.plans)
    from PIL import Image

    picture = Image.open(io.BytesIO(bytes(np.asarray(blobs[0]).astype(np.uint8).ravel())))
    assert picture.format == "JPEG" and picture.size == (256, 256)


def test_collision_is_marked_with_an_event_and_a_red_marker(tmp_path):
    log = synthetic_log(collide_at=10)
    path = record_episode(tmp_path / "crash.rrd", log, synthetic_map())
    s = read_back_summary(path)
    assert s["entities"]["world/collisions"]["frames"] == 1
    [(time_s, level, text)] = s["events"]
    assert time_s == pytest.approx(1.0) and level == "ERROR" and "collision with vehicle 7" in text
    flag = np.array([row[0] for row in column(path, "metrics/safety/collision", "Scalars:scalars")])
    assert flag[:10].sum() == 0 and flag[10:].all()  # the agent stands still in the ego's way
    ego_colours = column(path, "world/ego", "Boxes3D:colors")
    assert ego_colours[9] != ego_colours[10]  # red from the collision on
    gap = np.array([row[0] for row in column(path, "metrics/safety/nearest_gap_m", "Scalars:scalars")])
    assert gap[0] == pytest.approx(4.75) and gap[10] == pytest.approx(0.0)


def test_a_simulated_crash_is_marked(tmp_path):
    """Constant velocity rams the merging traffic on merge seed 0 (at 3.7 s with the current highway-env)."""
    from envs.env import ClosedLoopEnv
    from eval.policies import make_policy
    from eval.rollout import rollout
    from scenarios.catalog import get_scenario

    env = ClosedLoopEnv(dataclasses.replace(get_scenario("merge"), duration_s=5.0))
    try:
        result = rollout(env, make_policy("constant-velocity"), seed=0)
        static_map = env.unwrapped.backend.static_map()
    finally:
        env.close()
    if result.end_reason != "collision":
        pytest.skip(f"constant velocity no longer crashes on merge seed 0 ({result.end_reason})")
    s = read_back_summary(record_episode(tmp_path / "cv.rrd", result.log, static_map))
    assert s["num_frames"] == result.log.num_ticks
    assert s["entities"]["world/collisions"]["frames"] >= 1
    assert any(level == "ERROR" and text.startswith("collision with") for _, level, text in s["events"])


def test_plans_and_predictions_are_placed_in_the_world_frame(tmp_path):
    log = synthetic_log(ticks=12, agents=0, ego_yaw=np.pi / 2)  # heading north, no agents at all
    waypoints = np.stack([np.arange(1, PLAN_STEPS + 1) * 2.0, np.zeros(PLAN_STEPS)], -1)  # 2 m ahead per step
    predictions = AgentPredictions(
        np.array([3]), np.ones((1, PREDICTION_MODES, PREDICTION_STEPS, 2)), np.full((1, PREDICTION_MODES), 1 / 6))
    plans = [PlannedTrajectory(waypoints, predictions), PlannedTrajectory(waypoints)]
    path = record_episode(tmp_path / "plans.rrd", log, synthetic_map(), plans, plan_times_s=[0.0, 0.5])

    strips = column(path, "world/plan", "LineStrips3D:strips")
    assert len(strips) == 2
    first = np.array(strips[1][0])  # the plan at 0.5 s, ego at (2.5, 0) heading +y
    np.testing.assert_allclose(first[0], [2.5, 0.0, recording.DRAW_Z_M], atol=1e-6)  # starts at the ego
    np.testing.assert_allclose(first[1], [2.5, 2.0, recording.DRAW_Z_M], atol=1e-6)  # 2 m ahead = north
    predicted = column(path, "world/predictions", "LineStrips3D:strips")
    assert [len(row) for row in predicted] == [PREDICTION_MODES, 0]  # the second plan clears them
    np.testing.assert_allclose(np.array(predicted[0][0])[0], [-1.0, 1.0, recording.DRAW_Z_M], atol=1e-6)
    assert [len(row) for row in column(path, "world/agents", "Boxes3D:labels")] == [0] * log.num_ticks


def test_plan_times_must_match_the_plans_and_the_log(tmp_path):
    log = synthetic_log(ticks=5)
    plan = PlannedTrajectory(np.ones((PLAN_STEPS, 2)))
    with pytest.raises(RecordingError, match="2 plans but 1 plan times"):
        record_episode(tmp_path / "a.rrd", log, synthetic_map(), [plan, plan], [0.0])
    with pytest.raises(RecordingError, match="after the last logged tick"):
        record_episode(tmp_path / "a.rrd", log, synthetic_map(), [plan, plan])  # 2 Hz default: 0.5 s > 0.4 s
    assert not list(tmp_path.iterdir())


def test_a_failed_write_leaves_neither_a_partial_file_nor_a_temp_file(tmp_path, monkeypatch):
    path = tmp_path / "ep.rrd"
    record_episode(path, synthetic_log(), synthetic_map())
    before = path.read_bytes()

    def boom(*args, **kwargs):
        raise RuntimeError("killed mid-write")

    monkeypatch.setattr(recording, "_log_plans", boom)
    with pytest.raises(RecordingError, match="killed mid-write"):
        record_episode(path, synthetic_log(), synthetic_map())
    assert path.read_bytes() == before and [p.name for p in tmp_path.iterdir()] == ["ep.rrd"]


def test_bad_paths_and_files_error_clearly(tmp_path, monkeypatch):
    log, static_map = synthetic_log(ticks=3), synthetic_map()
    with pytest.raises(RecordingError, match="must end in .rrd"):
        record_episode(tmp_path / "ep.txt", log, static_map)
    (tmp_path / "file").write_text("not a directory")
    with pytest.raises(RecordingError, match="cannot write recording"):
        record_episode(tmp_path / "file" / "ep.rrd", log, static_map)
    with pytest.raises(FileNotFoundError, match="no recording at"):
        read_back_summary(tmp_path / "missing.rrd")
    (tmp_path / "junk.rrd").write_bytes(b"this is not a recording")
    with pytest.raises(RecordingError, match="not a readable rerun recording"):
        read_back_summary(tmp_path / "junk.rrd")
    with pytest.raises(FileNotFoundError):
        view(tmp_path / "missing.rrd")

    good = record_episode(tmp_path / "good.rrd", log, static_map)
    monkeypatch.setattr(recording, "viewer_command", lambda: None)
    with pytest.raises(ViewerUnavailableError, match="good.rrd is fine"):
        view(good)


def test_view_without_a_display_says_the_file_is_fine(tmp_path, monkeypatch):
    if not recording.sys.platform.startswith("linux"):
        pytest.skip("the display check is Linux-only")
    good = record_episode(tmp_path / "good.rrd", synthetic_log(ticks=3), synthetic_map())
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(recording.subprocess, "run", lambda *a, **k: pytest.fail("must not start a viewer"))
    with pytest.raises(ViewerUnavailableError, match="no display.*is fine.*rerun --serve-web"):
        view(good)
