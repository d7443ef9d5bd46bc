from eval.runner import EpisodeTask, run_episode


def test_untrained_small_sparsead_drives_a_full_episode():
    record = run_episode(EpisodeTask("merge", 0, "sparsead"))
    assert record["status"] == "ok", record["error"]
    assert record["steps"] > 0 and record["ticks"] > 0
    assert 0.0 <= record["episode_score"] <= 1.0
