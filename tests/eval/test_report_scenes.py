"""The report's scene pictures (`eval.report.scenes`), from a real expert log: the busiest tick, the
road users counted there by class, a PNG of the renderer's picture; no log, no picture; a failure is
reported, not raised."""

import base64
import io

import numpy as np
import pytest
from PIL import Image

pytest.importorskip("gymnasium")


@pytest.fixture(scope="module")
def expert_log(tmp_path_factory):
    from eval.collect import CollectTask, collect_episode
    from eval.runner import expert_log_path

    logs = tmp_path_factory.mktemp("logs")
    collect_episode(CollectTask("sumo-merge-light", 0, "test", "expert", str(logs)))
    return logs, expert_log_path(str(logs), "sumo-merge-light", 0)


def test_a_picture_of_the_busiest_tick_with_its_road_users(expert_log):
    from envs.render import RasterConfig
    from envs.shards import load_episode_log
    from eval.report.scenes import PICTURE_SCALE, _busiest_tick, scene_pictures

    logs, path = expert_log
    (picture,) = scene_pictures(logs, {"sumo-merge-light": [3, 0]})  # seed 3 has no log: the lowest that has
    assert (picture.scenario, picture.seed, picture.error) == ("sumo-merge-light", 0, "")
    log = load_episode_log(path)
    tick, near = _busiest_tick(log, RasterConfig().range_m)
    from envs.geometry import world_to_ego

    counts = []
    for t in range(log.num_ticks):  # agents within the range, per axis of the ego's frame, at every tick
        rel = world_to_ego(log.agent_boxes[t][:, 0:2].astype(np.float64), log.ego_boxes[t, 0:2], float(log.ego_boxes[t, 2]))
        counts.append(int((np.asarray(log.agent_valid[t], bool) & (np.abs(rel) <= 51.2).all(1)).sum()))
    assert tick == int(np.argmax(counts)) and near.sum() == max(counts) > 0  # the first of the busiest
    assert picture.agents_by_class == {"vehicle": max(counts)}
    assert picture.time_s == pytest.approx(log.time_s[tick] - log.time_s[0])
    image = np.asarray(Image.open(io.BytesIO(base64.b64decode(picture.png_b64))))
    size = RasterConfig().size_px * PICTURE_SCALE
    assert image.shape == (size, size, 3)
    np.testing.assert_array_equal(image[size // 2, size // 2], [60, 220, 120])  # the ego at the centre


def test_no_log_no_picture_and_a_failure_is_reported(expert_log, tmp_path):
    from eval.report.scenes import scene_pictures

    logs, path = expert_log
    assert scene_pictures(tmp_path, {"sumo-merge-light": [0]}) == []
    broken = tmp_path / "broken"
    target = broken / path.split(str(logs))[1].lstrip("/")
    target.parent.mkdir(parents=True)
    target.write_bytes(b"not a shard")
    (picture,) = scene_pictures(broken, {"sumo-merge-light": [0]})
    assert picture.png_b64 == "" and picture.error
