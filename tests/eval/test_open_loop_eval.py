"""Open-loop evaluation by replaying a collected expert episode (`eval.open_loop`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from envs.scene import AgentClass
from envs.trajectory import PREDICTION_MODES, AgentPredictions, PlannedTrajectory
from eval.metrics.open_loop import MOTION_MATCHING, PUBLISHED, l2_errors
from eval.metrics.perception import PERCEPTION_COLUMNS, PerceptionAccumulation, perception_metrics
from eval.open_loop import (
    EPISODE_MEAN,
    OPEN_LOOP_CHOICES,
    OpenLoopError,
    PrivilegedPolicyError,
    _sparse,
    _Targets,
    evaluate_open_loop,
    ground_truth_audit,
    open_loop_record,
)
from eval.policies import make_policy

CONVS = ("per_step", "running_mean")
HS = ("1s", "2s", "3s", "avg")
PLAN_METRICS = ("l2", "obj_col", "obj_box_col", "sparse_col", "sparse_col_unmasked")
MOTION = ("min_ade_m", "min_fde_m", "miss_rate", "epa")
OURS_PLAN = {f"{m}_{h}__{c}" for c in CONVS for h in HS for m in PLAN_METRICS}
PUBLISHED_PLAN = {f"{k}__published" for k in OURS_PLAN}
EXPECTED_COLUMNS = OURS_PLAN | PUBLISHED_PLAN | set(MOTION) | {f"{m}__published" for m in MOTION} | set(
    PERCEPTION_COLUMNS) | {"perception_frames", "frames", "act_time_s", "motion_matching", "open_loop_accum",
                           "perception_accum"} | {"pdms", "pdms_nc", "pdms_dac", "pdms_ttc", "pdms_ep", "pdms_comfort",
                                                  "pdms_frames"} | {"epdms", "epdms_unfiltered"} | {
    f"epdms_{t}" for t in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec")}
AUDIT_OURS = {f"gt_{m}_{h}__{c}" for c in CONVS for h in HS for m in ("obj_col", "obj_box_col", "sparse_col")}
AUDIT_COLUMNS = AUDIT_OURS | {f"{k}__published" for k in AUDIT_OURS}


@pytest.fixture(scope="session")
def collected(tmp_path_factory):
    """(the episode, its logs folder): a real expert log of merge, seed 0."""
    from eval.collect import CollectTask, collect_episode
    from envs.shards import load_episode

    root = tmp_path_factory.mktemp("open_loop_data")
    task = CollectTask("merge", 0, "test", "expert", str(root))
    record = collect_episode(task)
    assert record["status"] == "ok", record["error"]
    return load_episode(task.path), root


@pytest.fixture(scope="session")
def episode(collected):
    return collected[0]


# ---------------------------------------------------------------------------------------------- test policies
class ReplayFuture:
    """Not privileged: plays back the logged future it was handed (the labels), frame by frame."""

    privileged = False

    def __init__(self, labels, offset_xy=(0.0, 0.0), name="replay-future"):
        self.future = np.asarray(labels["ego_future_xy_m"], dtype=np.float64) + np.asarray(offset_xy)
        self.name = name
        self.frame = 0

    def reset(self, seed):
        self.frame = 0

    def act(self, observation):
        plan = PlannedTrajectory(self.future[self.frame])
        self.frame += 1
        return plan


class PerfectPredictor(ReplayFuture):
    """Replays the future and predicts every observed agent's logged future in all 6 modes."""

    def __init__(self, labels, extra_unknown_agent=False):
        super().__init__(labels, name="perfect-predictor")
        self.agents = np.asarray(labels["agent_futures_xy_m"], dtype=np.float64)
        self.extra = extra_unknown_agent

    def act(self, observation):
        f = self.frame
        real = np.flatnonzero(observation["agents_mask"] > 0.5)
        ids = np.rint(observation["agent_ids"][real]).astype(np.int64)
        trajs = np.repeat(self.agents[f, real][:, None], PREDICTION_MODES, axis=1)  # (N, 6, 12, 2)
        if self.extra:  # an agent nobody observed: no current centre, a false positive
            ids = np.append(ids, 10**6)
            trajs = np.concatenate([trajs, np.zeros((1,) + trajs.shape[1:])])
        scores = np.full((len(ids), PREDICTION_MODES), 1.0 / PREDICTION_MODES)
        plan = super().act(observation)
        return PlannedTrajectory(plan.waypoints_xy_m, AgentPredictions(ids, trajs, scores))


class ScaledFuture(ReplayFuture):
    """Plays back the logged future stretched by 1.5: an error that grows along the horizon."""

    def act(self, observation):
        plan = PlannedTrajectory(1.5 * self.future[self.frame])
        self.frame += 1
        return plan


class PerfectPerceiver(ReplayFuture):
    """Replays the future and reports, as extras["perception"], exactly what the observation shows."""

    def __init__(self, labels, drop_key=None):
        super().__init__(labels, name="perfect-perceiver")
        self.drop_key = drop_key

    def act(self, observation):
        plan = super().act(observation)
        real = observation["agents_mask"] > 0.5
        agents = observation["agents"][real]
        lines = observation["map_mask"] > 0.5
        perception = {
            "boxes": agents[:, :7], "box_scores": np.full(int(real.sum()), 0.9),
            "box_labels": np.rint(agents[:, 7]).astype(np.int64),
            "track_ids": np.rint(observation["agent_ids"][real]).astype(np.int64),
            "map_polylines": observation["map_points"][lines], "map_scores": np.full(int(lines.sum()), 0.8),
            "map_labels": np.rint(observation["map_types"][lines]).astype(np.int64),
        }
        if self.drop_key:
            perception.pop(self.drop_key)
        return PlannedTrajectory(plan.waypoints_xy_m, extras={"perception": perception})


class Failing:
    name = "failing"
    privileged = False

    def reset(self, seed):
        pass

    def act(self, observation):
        raise RuntimeError("planner exploded")


class Counting:
    """Wraps a policy; counts reset/act and whether its memory was carried into each act."""

    def __init__(self, inner):
        self.inner, self.name, self.privileged = inner, inner.name, inner.privileged
        self.resets, self.acts, self.memory_before = 0, 0, []

    def reset(self, seed):
        self.resets += 1
        self.inner.reset(seed)

    def act(self, observation):
        self.acts += 1
        self.memory_before.append(self.inner.memory.state is not None)
        return self.inner.act(observation)


def with_ghost(episode, boxes: np.ndarray, valid: np.ndarray, agent_class=AgentClass.VEHICLE):
    """The episode with one more logged agent (T, 5) world boxes, (T,) valid (not in the observations)."""
    log = episode.log
    new = dataclasses.replace(
        log,
        agent_ids=np.append(log.agent_ids, 10**6),
        agent_classes=np.append(log.agent_classes, int(agent_class)),
        agent_boxes=np.concatenate([log.agent_boxes, boxes[:, None]], axis=1),
        agent_velocities_xy_mps=np.concatenate([log.agent_velocities_xy_mps, np.zeros((log.num_ticks, 1, 2))], axis=1),
        agent_valid=np.concatenate([log.agent_valid, valid[:, None]], axis=1),
    )
    return dataclasses.replace(episode, log=new)


def plan_values(record):
    return {k: record[k] for k in record if k.split("_")[0] in ("l2", "obj", "sparse")}


# ---------------------------------------------------------------------------------------------- tests
def test_columns_are_exactly_the_documented_ones(episode):
    record = evaluate_open_loop(episode, make_policy("constant-velocity"))
    assert set(record) == EXPECTED_COLUMNS
    assert record["frames"] == episode.frames
    assert record["motion_matching"] == MOTION_MATCHING
    assert set(OPEN_LOOP_CHOICES) == {"harness", "columns", "conventions", "reduction", "pseudo_simulation"}
    # the same frames pseudo-simulated: constant velocity on a clean expert log scores, each term in [0, 1]
    assert record["pdms_frames"] > 0 and 0.0 <= record["pdms"] <= 1.0
    assert all(0.0 <= record[f"pdms_{t}"] <= 1.0 for t in ("nc", "dac", "ttc", "ep", "comfort"))
    # ... and NAVSIM v2's EPDMS of the same stretches, on the map the logged observations show
    assert 0.0 <= record["epdms_unfiltered"] <= record["epdms"] <= 1.0  # the human filter only drops penalties
    assert all(0.0 <= record[f"epdms_{t}"] <= 1.0 for t in ("nc", "dac", "ddc", "tlc", "ep", "ttc", "lk", "hc", "ec"))
    assert OPEN_LOOP_CHOICES["reduction"]["used"] == "pooled_over_frames"
    assert EPISODE_MEAN in OPEN_LOOP_CHOICES["reduction"]["alternatives"]
    assert {"gt_mask_denominator", "obj_col_gt_mask", "partial_future", "occupancy_raster", "sparse_box_centre",
            "sparse_heading", "motion_matching", "epa_clip", "miss", "invalid_last_step"} <= set(
        OPEN_LOOP_CHOICES["conventions"])


def test_published_columns_apply_the_published_conventions(episode):
    # A plan stretched by 1.5: the published L2 (VAD / SparseDrive) leaves out the frames whose logged future is
    # incomplete (the last 2.5 s of the log); computed directly on the complete frames it is the same number.
    record = evaluate_open_loop(episode, ScaledFuture(episode.labels))
    gt = np.asarray(episode.labels["ego_future_xy_m"], dtype=np.float64)
    valid = np.asarray(episode.labels["ego_future_valid"], dtype=bool)
    complete = valid.all(axis=1)
    assert 0 < complete.sum() < len(complete)
    direct = l2_errors(1.5 * gt[complete], gt[complete])
    ours = l2_errors(1.5 * gt, gt, valid)
    for c in CONVS:
        for h in HS:
            assert record[f"l2_{h}__{c}__published"] == pytest.approx(direct[c][f"l2_{h}"])
            assert record[f"l2_{h}__{c}"] == pytest.approx(ours[c][f"l2_{h}"])
    assert record["l2_avg__running_mean"] != pytest.approx(record["l2_avg__running_mean__published"])
    # Replaying the future: the published GT mask keeps masked steps as zeros, so every masked rate is 0 too.
    replay = evaluate_open_loop(episode, ReplayFuture(episode.labels))
    for c in CONVS:
        for m in ("obj_col", "obj_box_col", "sparse_col"):
            assert replay[f"{m}_avg__{c}__published"] == 0.0
    assert all(0.0 <= record[k] <= 1.0 for k in PUBLISHED_PLAN if not k.startswith("l2"))


def test_a_perfect_perceiver_scores_one_and_baselines_have_no_perception(episode, tmp_path):
    from eval.compare import perception_pooled
    from eval.store import ResultsStore

    record = evaluate_open_loop(episode, PerfectPerceiver(episode.labels))
    assert record["perception_frames"] == episode.frames
    assert record["det_map"] == pytest.approx(1.0) and record["det_nds"] == pytest.approx(1.0)
    assert (record["det_mate_m"], record["det_mase"], record["det_maoe_rad"], record["det_mave_mps"]) == \
        pytest.approx((0.0, 0.0, 0.0, 0.0), abs=1e-6)
    assert record["trk_amota"] == pytest.approx(1.0) and record["trk_id_switches"] == 0.0
    assert record["trk_amotp_m"] == pytest.approx(0.0, abs=1e-6)
    assert record["map_mean_ap"] == pytest.approx(1.0) and record["map_ap_0p5m"] == pytest.approx(1.0)
    # The stored accumulation gives the record's own values back.
    back = perception_metrics(PerceptionAccumulation.decode(record["perception_accum"]))
    assert back == pytest.approx({k: record[k] for k in PERCEPTION_COLUMNS}, nan_ok=True)
    # Through the results store (Parquet, DuckDB) and pooled per policy: the same values.
    store = ResultsStore(tmp_path / "run")
    store.write(open_loop_record(episode, "perfect", PerfectPerceiver(episode.labels)))
    pooled = perception_pooled(store.records())["perfect"]
    assert pooled["episodes"] == 1 and pooled["frames"] == episode.frames
    assert {k: pooled[k] for k in PERCEPTION_COLUMNS} == pytest.approx({k: record[k] for k in PERCEPTION_COLUMNS},
                                                                       nan_ok=True)
    cv = evaluate_open_loop(episode, make_policy("constant-velocity"))
    assert all(math.isnan(cv[k]) for k in PERCEPTION_COLUMNS)
    assert cv["perception_accum"] == "" and cv["perception_frames"] == 0
    broken = open_loop_record(episode, "broken", PerfectPerceiver(episode.labels, drop_key="track_ids"))
    assert broken["status"] == "failed" and "track_ids" in broken["error"]


def test_one_episode_pooled_equals_its_own_columns(episode):
    from eval.compare import pooled_value

    for policy in (PerfectPredictor(episode.labels, extra_unknown_agent=True), make_policy("constant-velocity")):
        record = {**open_loop_record(episode, "p", policy)}
        assert record["status"] == "ok"
        for k in OURS_PLAN | PUBLISHED_PLAN | set(MOTION) | {f"{m}__published" for m in MOTION}:
            v = pooled_value([record], k)
            assert v == pytest.approx(record[k], nan_ok=True), k


def test_the_audit_is_reduced_like_the_policies(collected):
    from eval.compare import ground_truth_audit as audit_logs

    episode, root = collected
    per_episode = ground_truth_audit(episode)
    rows = audit_logs(root)
    assert {r["metric"] for r in rows} == {f"{m}{s}" for m in (
        "obj_col_avg__running_mean", "obj_box_col_avg__running_mean", "sparse_col_avg__running_mean",
        "obj_col_avg__per_step", "obj_box_col_avg__per_step", "sparse_col_avg__per_step") for s in ("", "__published")}
    for r in rows:  # one episode: pooled and the mean of episode rates are its own rate
        assert r["reduction"] == "pooled_over_frames" and r["episodes"] == 1
        assert r["rate"] == r["rate_pooled"] == pytest.approx(per_episode[f"gt_{r['metric']}"])
        assert r["rate_episode_mean"] == pytest.approx(r["rate"])
    assert {r["reduction"] for r in audit_logs(root, reduction=EPISODE_MEAN)} == {EPISODE_MEAN}
    with pytest.raises(ValueError, match="unknown reduction"):
        audit_logs(root, reduction="median")


def test_replaying_the_future_scores_zero_l2_and_the_audit_rates(episode):
    record = evaluate_open_loop(episode, ReplayFuture(episode.labels))
    audit = ground_truth_audit(episode)
    for c in CONVS:
        for h in HS:
            assert record[f"l2_{h}__{c}"] == pytest.approx(0.0, abs=1e-9)
            assert record[f"sparse_col_unmasked_{h}__{c}"] == audit[f"gt_sparse_col_{h}__{c}"]
            for masked in ("obj_col", "obj_box_col", "sparse_col"):
                assert record[f"{masked}_{h}__{c}"] == 0.0
    assert math.isnan(record["min_ade_m"]) and math.isnan(record["epa"])  # no predictions


def test_replay_against_a_logged_collision_is_masked_but_counted_unmasked(episode):
    # An agent sitting on the ego for the first 6 s: the logged trajectory "collides" there.
    log = episode.log
    valid = log.time_s < 6.0
    ghost = with_ghost(episode, log.ego_boxes.copy(), valid)
    audit = ground_truth_audit(ghost)
    assert 0.0 < audit["gt_sparse_col_avg__running_mean"] < 1.0
    assert 0.0 < audit["gt_obj_box_col_avg__running_mean"] < 1.0
    assert 0.0 < audit["gt_obj_col_avg__per_step"] < 1.0
    record = evaluate_open_loop(ghost, ReplayFuture(ghost.labels))
    for c in CONVS:
        for h in HS:
            assert record[f"sparse_col_unmasked_{h}__{c}"] == pytest.approx(audit[f"gt_sparse_col_{h}__{c}"])
            for masked in ("obj_col", "obj_box_col", "sparse_col"):
                assert record[f"{masked}_{h}__{c}"] == 0.0  # the logged collisions are excluded
    # Constant velocity drives through the ghost too: masked rates drop those frames, unmasked keep them.
    cv = evaluate_open_loop(ghost, make_policy("constant-velocity"))
    assert cv["sparse_col_unmasked_1s__per_step"] >= audit["gt_sparse_col_1s__per_step"] > cv["sparse_col_1s__per_step"]


def test_static_obstacles_count_for_sparse_but_are_not_rasterised(episode):
    log = episode.log
    ghost = with_ghost(episode, log.ego_boxes.copy(), log.time_s < 6.0, AgentClass.STATIC)
    audit = ground_truth_audit(ghost)
    assert audit["gt_sparse_col_avg__running_mean"] > 0.0
    assert audit["gt_obj_box_col_avg__running_mean"] == 0.0 and audit["gt_obj_col_avg__running_mean"] == 0.0


def test_sparse_uses_the_real_ego_length(episode):
    # A thin box just in front of the real 5 m ego, beyond the 4.084 m nuScenes box's front.
    log = episode.log
    length = float(episode.obs["ego_status"][0, 3])
    assert length > 4.5
    boxes = log.ego_boxes.copy()
    ahead = length / 2.0 + 0.05
    boxes[:, 0] += ahead * np.cos(boxes[:, 2])
    boxes[:, 1] += ahead * np.sin(boxes[:, 2])
    boxes[:, 3], boxes[:, 4] = 0.2, 1.0
    ghost = with_ghost(episode, boxes, np.ones(log.num_ticks, dtype=bool))
    assert ground_truth_audit(ghost)["gt_sparse_col_avg__running_mean"] > 0.5
    obs = dict(ghost.obs)
    obs["ego_status"] = obs["ego_status"].copy()
    obs["ego_status"][:, 3:5] = (4.084, 1.85)
    nuscenes_sized = dataclasses.replace(ghost, obs=obs)
    assert ground_truth_audit(nuscenes_sized)["gt_sparse_col_avg__running_mean"] == 0.0


def test_ego_size_groups_match_the_single_size_path(episode):
    targets = _Targets(episode)
    plans = targets.gt + np.array([0.5, 1.5])
    uniform = _sparse(plans, targets)
    targets.ego_size = targets.ego_size.copy()
    targets.ego_size[::2, 1] += 1e-9  # two "sizes", the same box
    assert _sparse(plans, targets) == uniform


def test_constant_lateral_offset_gives_l2_of_exactly_one(episode):
    record = evaluate_open_loop(episode, ReplayFuture(episode.labels, offset_xy=(0.0, 1.0)))
    for c in CONVS:
        for h in HS:
            assert record[f"l2_{h}__{c}"] == pytest.approx(1.0, abs=1e-9)


def test_constant_velocity_gives_finite_values(episode):
    record = evaluate_open_loop(episode, make_policy("constant-velocity"))
    values = plan_values(record)
    assert len(values) == 80  # 40 ours, 40 published
    assert all(np.isfinite(v) for v in values.values()), values
    assert record["l2_3s__per_step"] > record["l2_1s__per_step"] > 0.0
    assert all(0.0 <= v <= 1.0 for k, v in values.items() if not k.startswith("l2"))
    assert all(math.isnan(record[k]) for k in ("min_ade_m", "min_fde_m", "miss_rate", "epa"))


def test_perfect_predictions_give_zero_error_and_full_epa(episode):
    record = evaluate_open_loop(episode, PerfectPredictor(episode.labels))
    assert record["min_ade_m"] == pytest.approx(0.0, abs=1e-6)
    assert record["min_fde_m"] == pytest.approx(0.0, abs=1e-6)
    assert record["miss_rate"] == 0.0
    assert record["epa"] == 1.0
    # One unobserved agent predicted at every frame: never matched, half a false positive each.
    extra = evaluate_open_loop(episode, PerfectPredictor(episode.labels, extra_unknown_agent=True))
    assert extra["min_ade_m"] == record["min_ade_m"] and extra["miss_rate"] == 0.0
    real = episode.obs["agents_mask"] > 0.5
    evaluable = (episode.labels["agent_futures_valid"].any(axis=-1) & real).sum()
    assert extra["epa"] == pytest.approx((evaluable - 0.5 * episode.frames) / evaluable)


def test_untrained_tiny_sparsead_runs_every_frame_with_its_memory(episode):
    from sparsead.policy import SparseADPolicy

    policy = Counting(SparseADPolicy.untrained("tiny"))
    record = evaluate_open_loop(episode, policy)
    assert policy.resets == 1 and policy.acts == episode.frames == record["frames"]
    assert policy.memory_before == [False] + [True] * (episode.frames - 1)  # never reset along the log
    for k in ("min_ade_m", "min_fde_m", "miss_rate", "epa"):
        assert np.isfinite(record[k]), k
    assert 0.0 <= record["miss_rate"] <= 1.0 and record["epa"] <= 1.0
    assert all(np.isfinite(v) for v in plan_values(record).values())
    assert record["act_time_s"] > 0.0


def test_the_expert_is_refused_by_name(episode):
    with pytest.raises(PrivilegedPolicyError, match="'expert' is privileged"):
        evaluate_open_loop(episode, make_policy("expert"))
    record = open_loop_record(episode, "expert", make_policy("expert"))
    assert record["status"] == "failed" and "expert" in record["error"] and "privileged" in record["error"]


def test_audit_columns_exist_and_are_rates(episode):
    audit = ground_truth_audit(episode)
    assert set(audit) == AUDIT_COLUMNS | {"frames", "simulator"}
    assert PUBLISHED.name == "published"
    assert audit["frames"] == episode.frames and audit["simulator"] == "highway-env"
    assert all(0.0 <= audit[k] <= 1.0 for k in AUDIT_COLUMNS)


def test_record_of_a_good_and_a_failing_policy(episode):
    ok = open_loop_record(episode, "constant-velocity", make_policy("constant-velocity"))
    assert {k: ok[k] for k in ("policy", "scenario", "seed", "agents", "family", "simulator", "status", "error")} == {
        "policy": "constant-velocity", "scenario": "merge", "seed": 0, "agents": "open-loop", "family": "merge",
        "simulator": "highway-env", "status": "ok", "error": ""}
    failed = open_loop_record(episode, "failing", Failing())
    assert failed["status"] == "failed" and "planner exploded" in failed["error"]
    assert set(failed) == set(ok)  # same schema for the store
    assert failed["frames"] == 0 and math.isnan(failed["l2_avg__running_mean"])


def test_non_expert_sources_and_logless_episodes_are_refused(episode):
    dart = dataclasses.replace(episode, meta=dataclasses.replace(episode.meta, source="dart"))
    with pytest.raises(OpenLoopError, match="dart"):
        evaluate_open_loop(dart, make_policy("constant-velocity"))
    logless = dataclasses.replace(episode, log=None)
    record = open_loop_record(logless, "constant-velocity", make_policy("constant-velocity"))
    assert record["status"] == "failed" and "without its log" in record["error"]


def test_evaluation_is_deterministic(episode):
    from sparsead.policy import SparseADPolicy

    a = open_loop_record(episode, "sparsead", SparseADPolicy.untrained("tiny", seed=3))
    b = open_loop_record(episode, "sparsead", SparseADPolicy.untrained("tiny", seed=3))
    assert a["status"] == b["status"] == "ok"
    a.pop("act_time_s"), b.pop("act_time_s")  # wall-clock timing, the only thing allowed to differ
    assert a.keys() == b.keys()
    for k in a:
        assert a[k] == b[k] or (isinstance(a[k], float) and math.isnan(a[k]) and math.isnan(b[k])), k
