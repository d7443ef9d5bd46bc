"""Expert data collection: shards, labels against the log, splits, resuming, refusals."""

from __future__ import annotations

import json

import numpy as np
import pytest

from envs.geometry import world_to_ego
from eval.cli import main
from eval.collect import CollectTask, collect_episode
from envs.shards import (
    DatasetError,
    episode_files,
    future_agent_boxes,
    load_episode,
    read_manifest,
    write_manifest,
)


@pytest.fixture(scope="module")
def merge_shards(tmp_path_factory):
    root = tmp_path_factory.mktemp("data")
    records = [collect_episode(CollectTask("merge", 3, "train", source, str(root))) for source in ("expert", "dart")]
    records.append(collect_episode(CollectTask("merge", 4, "val", "expert", str(root))))
    assert all(r["status"] == "ok" for r in records), records
    write_manifest(root)
    return root


def test_ego_future_is_the_logged_ego_in_the_frames_ego_frame(merge_shards):
    ep = load_episode(merge_shards / "episodes" / "merge__seed3__expert.npz")
    tpp = ep.meta.ticks_per_plan
    f = 4
    tick = int(ep.labels["frame_tick"][f])
    assert tick == f * tpp
    ego = ep.log.ego_boxes
    expected = world_to_ego(ego[tick + tpp * np.arange(1, 7), :2], ego[tick, :2], ego[tick, 2])
    np.testing.assert_allclose(ep.labels["ego_future_xy_m"][f], expected, atol=1e-4)
    # clean expert episodes are labelled with their own logged future
    np.testing.assert_array_equal(ep.labels["plan_target_xy_m"], ep.labels["ego_future_xy_m"])
    # the last frame's future runs past the end of the log: invalid, not extrapolated
    assert not ep.labels["ego_future_valid"][-1].all()


def test_agent_futures_follow_the_observation_slots_by_id(merge_shards):
    ep = load_episode(merge_shards / "episodes" / "merge__seed3__expert.npz")
    tpp = ep.meta.ticks_per_plan
    f = 2
    tick = int(ep.labels["frame_tick"][f])
    slot = int(np.flatnonzero(ep.obs["agents_mask"][f] > 0.5)[0])
    agent_id = int(ep.obs["agent_ids"][f, slot])
    j = int(np.flatnonzero(ep.log.agent_ids == agent_id)[0])
    k = 3  # 2 s ahead
    world = ep.log.agent_boxes[tick + tpp * (k + 1), j, :2]
    expected = world_to_ego(world[None], ep.log.ego_boxes[tick, :2], ep.log.ego_boxes[tick, 2])[0]
    assert ep.labels["agent_futures_valid"][f, slot, k]
    np.testing.assert_allclose(ep.labels["agent_futures_xy_m"][f, slot, k], expected, atol=1e-4)
    # padding slots have no future
    pad = ep.obs["agents_mask"][f] < 0.5
    assert not ep.labels["agent_futures_valid"][f, pad].any()
    # the observation's current agent position is where the agent is in the log at that tick
    np.testing.assert_allclose(ep.obs["agents"][f, slot, :2],
                               world_to_ego(ep.log.agent_boxes[tick, j, None, :2], ep.log.ego_boxes[tick, :2],
                                            ep.log.ego_boxes[tick, 2])[0], atol=1e-3)


def test_dart_episode_is_labelled_with_the_experts_plan_not_its_noisy_future(merge_shards):
    clean = load_episode(merge_shards / "episodes" / "merge__seed3__expert.npz")
    dart = load_episode(merge_shards / "episodes" / "merge__seed3__dart.npz")
    assert dart.meta.noise["steering_std_rad"] > 0
    np.testing.assert_array_equal(dart.labels["plan_target_xy_m"], dart.labels["driven_plan_xy_m"])
    assert np.abs(dart.labels["plan_target_xy_m"] - dart.labels["ego_future_xy_m"]).max() > 0.5
    # the noise moved the ego off the clean run
    n = min(clean.log.num_ticks, dart.log.num_ticks)
    assert np.abs(clean.log.ego_boxes[:n, :2] - dart.log.ego_boxes[:n, :2]).max() > 0.1


def test_manifest_lists_splits_by_seed(merge_shards):
    manifest = read_manifest(merge_shards)
    assert manifest["episodes_by_split"] == {"train": 2, "val": 1, "test": 0}
    assert {e["seed"] for e in manifest["episodes"] if e["split"] == "train"} == {3}
    assert len(episode_files(merge_shards, ["train"], ["expert"])) == 1
    frames = sum(e["frames"] for e in manifest["episodes"] if e["split"] == "val")
    assert manifest["frames_by_split"]["val"] == frames > 0


def test_future_agent_boxes_are_ego_frame_boxes_of_all_logged_agents(merge_shards):
    ep = load_episode(merge_shards / "episodes" / "merge__seed3__expert.npz")
    tpp = ep.meta.ticks_per_plan
    boxes, valid = future_agent_boxes(ep.log, 0, tpp)
    assert boxes.shape[0] == 6 and boxes.shape[2] == 5 and valid.shape == boxes.shape[:2]
    assert valid.any()
    lengths = boxes[..., 3][valid]
    assert (lengths > 2.0).all()  # real box sizes, not placeholders


def test_collect_cli_resumes_without_rewriting_and_refuses_overlapping_splits(tmp_path, capsys):
    suite = tmp_path / "one.toml"
    suite.write_text('[suite]\nname = "one"\ndescription = "d"\nscenarios = ["merge"]\nseeds = [9]\n')
    args = ["collect", "--suite", str(suite), "--train-seeds", "5", "--val-seeds", "6", "--sources", "expert",
            "--out", str(tmp_path / "d"), "--workers", "1"]
    assert main(args) == 0
    files = sorted((tmp_path / "d" / "episodes").glob("*.npz"))
    assert [f.name for f in files] == ["merge__seed5__expert.npz", "merge__seed6__expert.npz", "merge__seed9__expert.npz"]
    mtimes = [f.stat().st_mtime_ns for f in files]
    assert main(args) == 0
    assert [f.stat().st_mtime_ns for f in files] == mtimes
    assert "(3 already there)" in " ".join(capsys.readouterr().out.split())  # rich wraps lines
    assert main([*args[:-4], "--val-seeds", "5", "--out", str(tmp_path / "e")]) == 2


def test_collect_cli_refuses_a_negative_merge_headway(tmp_path, capsys):
    args = ["collect", "--suite", "smoke", "--sources", "expert,dagger", "--planner-merge-headway", "-0.5",
            "--out", str(tmp_path / "d")]
    assert main(args) == 2
    assert "--planner-merge-headway" in capsys.readouterr().err
    assert not (tmp_path / "d").exists()


def test_shards_record_the_ego_past_they_were_recorded_with(merge_shards, tmp_path):
    """By default frame 0 sees no ego past; with a steady past it sees five valid past poses; each
    shard's meta says which."""
    empty = load_episode(merge_shards / "episodes" / "merge__seed3__expert.npz")
    assert empty.meta.ego_history_at_start == "empty" and not empty.obs["ego_history_mask"][0].any()
    rec = collect_episode(CollectTask("merge", 3, "train", "expert", str(tmp_path), ego_history_at_start="steady"))
    assert rec["status"] == "ok", rec
    steady = load_episode(tmp_path / "episodes" / "merge__seed3__expert.npz")
    assert steady.meta.ego_history_at_start == "steady" and steady.obs["ego_history_mask"][0].all()
    # The past only changes what the planner sees: the expert drives the same episode.
    np.testing.assert_array_equal(empty.labels["ego_future_xy_m"], steady.labels["ego_future_xy_m"])
    with pytest.raises(ValueError, match="ego_history_at_start"):
        CollectTask("merge", 3, "train", ego_history_at_start="logged")


def test_perturbed_sources_are_refused_on_sumo(tmp_path):
    rec = collect_episode(CollectTask("sumo-merge-light", 0, "train", "dart", str(tmp_path)))
    assert rec["status"] == "failed" and "simulator's driver" in rec["error"]
    assert not (tmp_path / "episodes").exists() or not any((tmp_path / "episodes").iterdir())


def test_dagger_episode_is_driven_by_the_policy_and_labelled_by_the_expert(tmp_path):
    rec = collect_episode(CollectTask("merge", 2, "train", "dagger", str(tmp_path), driver="constant-velocity"))
    assert rec["status"] == "ok", rec
    ep = load_episode(tmp_path / "episodes" / "merge__seed2__dagger.npz")
    assert ep.meta.driver == "constant-velocity"
    driven, target = ep.labels["driven_plan_xy_m"], ep.labels["plan_target_xy_m"]
    assert np.abs(driven[..., 1]).max() < 1e-6  # constant velocity drives straight in its own frame
    assert not np.allclose(driven, target)


def test_a_broken_shard_is_named_in_the_error(tmp_path):
    bad = tmp_path / "episodes" / "x__seed0__expert.npz"
    bad.parent.mkdir(parents=True)
    bad.write_bytes(b"not a zip")
    with pytest.raises(DatasetError, match="x__seed0__expert.npz"):
        load_episode(bad)
    (tmp_path / "manifest.json").write_text(json.dumps({"format": "other/0", "episodes": []}))
    with pytest.raises(DatasetError, match="field 'format'"):
        read_manifest(tmp_path)


def test_our_planner_can_label_perturbed_sumo_states(tmp_path):
    options = (("merge_headway_s", 0.5), ("use_autopilot", False))
    task = CollectTask("sumo-merge-light", 1, "train", "dart", str(tmp_path), expert_options=options)
    rec = collect_episode(task)
    assert rec["status"] == "ok", rec
    ep = load_episode(task.path)
    assert ep.meta.simulator == "sumo" and ep.meta.source == "dart"
    assert ep.meta.labeller_options == dict(options)  # which planner labelled it, in the shard
    np.testing.assert_array_equal(ep.labels["plan_target_xy_m"], ep.labels["driven_plan_xy_m"])
    assert ep.labels["plan_target_xy_m"][5:, -1, 0].max() > 5.0  # real plans ahead, not the autopilot's stand-in


def test_a_tagged_dagger_round_sits_beside_the_first_and_both_train(tmp_path):
    from eval.collect import plan_collection
    from envs.shards import episode_files

    for tag in ("", "round2"):
        rec = collect_episode(CollectTask("merge", 2, "train", "dagger", str(tmp_path), driver="constant-velocity", tag=tag))
        assert rec["status"] == "ok", rec
    write_manifest(tmp_path)
    names = sorted(p.name for p in episode_files(tmp_path, ["train"], ["dagger"]))
    assert names == ["merge__seed2__dagger-round2.npz", "merge__seed2__dagger.npz"]
    tasks = plan_collection(["merge"], {"train": (2,)}, str(tmp_path), ("expert", "dagger"), tag="round2")
    assert [t.key for t in tasks] == ["merge__seed2__expert", "merge__seed2__dagger-round2"]  # the expert has no rounds
    with pytest.raises(ValueError, match="tag"):
        CollectTask("merge", 2, "train", "dagger", str(tmp_path), tag="Round 2")
