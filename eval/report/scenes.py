"""The report's scene pictures: one bird's-eye view per scenario, drawn from the expert's logged run.

`scene_pictures(logs_dir, seeds_by_scenario)` takes, per scenario, the expert log of its lowest seed found in
`logs_dir` (the run's `expert_logs/`), the tick with the most agents within the renderer's range (the
earliest of equals), the scenario's static map (its env reset with that seed: the map the episode drove on)
and draws `envs.render.BevRenderer.rgb` of that scene: ego (green) up, the drivable area, lanes, crossings,
vehicles blue, every other class (pedestrians, cyclists, parked and queued cars) orange, pedestrians and
cyclists also marked by a yellow and a cyan dot. An episode log keeps
no light states and no plan, so neither is drawn. A scenario whose picture cannot be made gets its error
instead: a report never fails for a picture.
"""

from __future__ import annotations

import base64
import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

PICTURE_SCALE = 3  # screen pixels per raster pixel: 384 x 384 for the default 128 x 128 raster


@dataclass(frozen=True)
class ScenePicture:
    scenario: str
    seed: int
    time_s: float = float("nan")  # of the pictured tick, from the episode's start
    agents_by_class: dict[str, int] = field(default_factory=dict)  # AgentClass name -> agents within range
    png_b64: str = ""
    error: str = ""  # why there is no picture


def _busiest_tick(log, range_m: float) -> tuple[int, np.ndarray]:
    """The tick with the most valid agents within `range_m` of the ego (per axis, its frame), and that mask."""
    from envs.geometry import world_to_ego

    best, best_mask = 0, np.zeros(len(log.agent_ids), dtype=bool)
    for tick in range(log.num_ticks):
        box = log.ego_boxes[tick]
        rel = world_to_ego(np.asarray(log.agent_boxes[tick][:, 0:2], dtype=np.float64), box[0:2], float(box[2]))
        near = np.asarray(log.agent_valid[tick], dtype=bool) & (np.abs(rel) <= range_m).all(axis=1)
        if near.sum() > best_mask.sum():
            best, best_mask = tick, near
    return best, best_mask


def scene_picture(log_path: str | Path, scenario: str, seed: int) -> ScenePicture:
    from PIL import Image

    from envs.env import ClosedLoopEnv
    from envs.render import BevRenderer, RasterConfig, scenes_at_ticks
    from envs.scene import AgentClass
    from envs.shards import load_episode_log
    from scenarios.catalog import get_scenario

    log = load_episode_log(log_path)
    env = ClosedLoopEnv(get_scenario(scenario))
    try:
        env.reset(seed=seed)
        static_map = env.unwrapped.backend.static_map()
    finally:
        env.close()
    config = RasterConfig()
    tick, near = _busiest_tick(log, config.range_m)
    scene = next(scenes_at_ticks(log, [tick], static_map, range_m=config.range_m))
    picture = BevRenderer(static_map, config).rgb(scene, scale=PICTURE_SCALE)
    buf = io.BytesIO()
    Image.fromarray(picture).save(buf, format="PNG")
    classes = np.asarray(log.agent_classes)[near]
    counts = {AgentClass(int(c)).name.lower(): int((classes == c).sum()) for c in sorted(set(classes.tolist()))}
    return ScenePicture(scenario, seed, float(log.time_s[tick] - log.time_s[0]), counts,
                        base64.b64encode(buf.getvalue()).decode("ascii"))


def scene_pictures(logs_dir: str | Path, seeds_by_scenario: Mapping[str, Sequence[int]]) -> list[ScenePicture]:
    """One picture per scenario (in name order) that has an expert log of one of its seeds in `logs_dir`."""
    from eval.runner import expert_log_path

    out = []
    for scenario in sorted(seeds_by_scenario):
        seed = next((s for s in sorted(seeds_by_scenario[scenario])
                     if Path(expert_log_path(str(logs_dir), scenario, s)).is_file()), None)
        if seed is None:
            continue
        try:
            out.append(scene_picture(expert_log_path(str(logs_dir), scenario, seed), scenario, seed))
        except Exception as err:  # a report never fails for a picture
            out.append(ScenePicture(scenario, seed, error=f"{type(err).__name__}: {err}"))
    return out
