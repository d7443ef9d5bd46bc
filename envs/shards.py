"""Expert episodes on disk: the training data and the open-loop evaluation's logs.

One compressed `.npz` shard per episode (scenario, seed, source), written atomically, holding

- `obs__<key>` (F, ...): the observation the driver saw at each 0.5 s frame (see
  `envs.observation`; every key, so the scene contract, its 5 past frames, command and ids),
- the labels of each frame, in that frame's ego frame (x forward, y left, metres, box centres):
  `ego_future_xy_m` (F, 6, 2) / `ego_future_yaw_rad` (F, 6) / `ego_future_valid` (F, 6): the
  logged ego at t + 0.5 ... 3 s; `agent_futures_xy_m` (F, A, 12, 2) / `agent_futures_valid`
  (F, A, 12): the logged future of the agent in each observation slot, matched by id;
  `plan_target_xy_m` (F, 6, 2) / `plan_target_valid` (F, 6): what the planner is trained to
  output (the logged future for clean expert runs; the expert's own plan from that state when
  the executed controls were perturbed (DART) or another policy drove (DAgger));
  `driven_plan_xy_m` (F, 6, 2): the plan that was executed,
- `log__*`: the whole episode at the simulator rate (`envs.episode_log.log_to_arrays`),
- `meta`: a JSON string (`EpisodeMeta`).

`manifest.json` in the dataset root lists every shard with its split; splits are by seed, never
by frame, so no scene leaks between them.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Iterable

import numpy as np

from envs.episode_log import EpisodeLog, log_from_arrays, log_to_arrays
from envs.geometry import world_to_ego, wrap_angle
from envs.trajectory import PLAN_STEPS, PREDICTION_STEPS

FORMAT_VERSION = "sparsead-expert-episode/1"
MANIFEST = "manifest.json"
SPLITS = ("train", "val", "test")
SOURCES = ("expert", "dart", "dagger")  # clean expert; expert under control noise; policy-driven, expert-labelled


class DatasetError(ValueError):
    """A shard or manifest that cannot be used; the message names the file and the problem."""


@dataclass(frozen=True)
class EpisodeMeta:
    scenario: str
    seed: int
    simulator: str
    family: str
    source: str  # one of SOURCES
    split: str  # one of SPLITS
    frames: int
    ticks: int
    sim_dt_s: float
    ticks_per_plan: int
    end_reason: str
    driver: str = "expert"  # the policy whose plans were executed
    noise: dict = field(default_factory=dict)  # control noise of a DART episode
    format: str = FORMAT_VERSION
    code_commit: str = ""
    # `ObservationConfig.ego_history_at_start` of the env that recorded it (shards from before the option
    # existed had no past before t = 0)
    ego_history_at_start: str = "empty"
    # Options of the expert that labelled a dart / dagger episode (`eval.policies.expert.ExpertPolicy`), e.g.
    # use_autopilot false, merge_headway_s; empty: the defaults (and every shard from before this field)
    labeller_options: dict = field(default_factory=dict)

    @property
    def key(self) -> str:
        return shard_key(self.scenario, self.seed, self.source)


@dataclass(frozen=True, eq=False)
class EpisodeData:
    meta: EpisodeMeta
    obs: dict[str, np.ndarray]  # key -> (F, ...) float32
    labels: dict[str, np.ndarray]  # label name -> (F, ...)
    log: EpisodeLog | None  # None when loaded with `with_log=False`

    @property
    def frames(self) -> int:
        return self.meta.frames

    def observation(self, frame: int) -> dict[str, np.ndarray]:
        return {k: v[frame] for k, v in self.obs.items()}


# ----------------------------------------------------------------------------------------------
def ego_future_labels(log: EpisodeLog, frame_ticks: np.ndarray, ticks_per_plan: int,
                      steps: int = PLAN_STEPS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Logged ego centre at t + 0.5 s ... in each frame's ego frame.

    Returns xy (F, steps, 2), yaw (F, steps) relative to the frame's heading, valid (F, steps):
    False past the log's end (the episode ended: collision, route end or time limit).
    """
    f = len(frame_ticks)
    xy = np.zeros((f, steps, 2))
    yaw = np.zeros((f, steps))
    valid = np.zeros((f, steps), dtype=bool)
    boxes = log.ego_boxes
    for i, tick in enumerate(frame_ticks):
        future = tick + ticks_per_plan * np.arange(1, steps + 1)
        ok = future < log.num_ticks
        origin = boxes[tick]
        pts = boxes[future[ok]]
        xy[i, ok] = world_to_ego(pts[:, :2], origin[:2], origin[2])
        yaw[i, ok] = wrap_angle(pts[:, 2] - origin[2])
        valid[i, ok] = True
    return xy, yaw, valid


def agent_future_labels(log: EpisodeLog, frame_ticks: np.ndarray, ticks_per_plan: int, agent_ids: np.ndarray,
                        agents_mask: np.ndarray, steps: int = PREDICTION_STEPS) -> tuple[np.ndarray, np.ndarray]:
    """Logged future centres of the agents in each frame's observation slots, ego frame.

    agent_ids, agents_mask (F, A) from the observations -> xy (F, A, steps, 2), valid (F, A, steps).
    """
    f, a = agent_ids.shape
    xy = np.zeros((f, a, steps, 2))
    valid = np.zeros((f, a, steps), dtype=bool)
    slot_of = {int(i): j for j, i in enumerate(log.agent_ids.tolist())}
    for i, tick in enumerate(frame_ticks):
        origin = log.ego_boxes[tick]
        future = tick + ticks_per_plan * np.arange(1, steps + 1)
        in_log = future < log.num_ticks
        for k in np.flatnonzero(agents_mask[i] > 0.5):
            slot = slot_of.get(int(round(float(agent_ids[i, k]))))
            if slot is None:
                continue
            ok = in_log.copy()
            ok[in_log] = log.agent_valid[future[in_log], slot]
            if ok.any():
                xy[i, k, ok] = world_to_ego(log.agent_boxes[future[ok], slot, :2], origin[:2], origin[2])
                valid[i, k, ok] = True
    return xy, valid


def future_agent_boxes(log: EpisodeLog, tick: int, ticks_per_plan: int, steps: int = PLAN_STEPS,
                       max_range_m: float = 80.0) -> tuple[np.ndarray, np.ndarray]:
    """Every logged agent's box at t + 0.5 s ... in the ego frame of `tick` (for collision metrics).

    Returns boxes (steps, N, 5) x, y, yaw, length, width and valid (steps, N); agents farther than
    `max_range_m` at every step are left out (they cannot touch a 3 s plan).
    """
    origin = log.ego_boxes[tick]
    future = tick + ticks_per_plan * np.arange(1, steps + 1)
    in_log = future < log.num_ticks
    n = log.agent_ids.shape[0]
    boxes = np.zeros((steps, n, 5))
    valid = np.zeros((steps, n), dtype=bool)
    idx = future[in_log]
    if n and len(idx):
        world = log.agent_boxes[idx]  # (s, N, 5)
        local = world_to_ego(world[..., :2].reshape(-1, 2), origin[:2], origin[2]).reshape(len(idx), n, 2)
        boxes[in_log, :, 0:2] = local
        boxes[in_log, :, 2] = wrap_angle(world[..., 2] - origin[2])
        boxes[in_log, :, 3:5] = world[..., 3:5]
        valid[in_log] = log.agent_valid[idx] & (np.linalg.norm(local, axis=-1) < max_range_m)
    keep = valid.any(axis=0)
    return boxes[:, keep], valid[:, keep]


# ----------------------------------------------------------------------------------------------
def save_episode(path: str | Path, meta: EpisodeMeta, obs: dict[str, np.ndarray], labels: dict[str, np.ndarray],
                 log: EpisodeLog) -> Path:
    """Write one shard atomically (temp file, then rename), so a killed run leaves no half file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {f"obs__{k}": np.asarray(v, dtype=np.float32) for k, v in obs.items()}
    arrays.update({f"label__{k}": np.asarray(v) for k, v in labels.items()})
    arrays.update(log_to_arrays(log))
    arrays["meta"] = np.asarray(json.dumps(asdict(meta)))
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    with open(tmp, "wb") as fh:
        np.savez_compressed(fh, **arrays)
    os.replace(tmp, path)
    return path


def read_meta(path: str | Path) -> EpisodeMeta:
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            raw = json.loads(str(z["meta"]))
    except (OSError, ValueError, KeyError) as err:
        raise DatasetError(f"{path}: not a readable episode shard ({type(err).__name__}: {err})") from None
    if raw.get("format") != FORMAT_VERSION:
        raise DatasetError(f"{path}: field 'meta.format': expected {FORMAT_VERSION!r}, got {raw.get('format')!r}")
    return EpisodeMeta(**raw)


def load_episode(path: str | Path, with_log: bool = True) -> EpisodeData:
    path = Path(path)
    meta = read_meta(path)
    with np.load(path, allow_pickle=False) as z:
        obs = {k[5:]: z[k] for k in z.files if k.startswith("obs__")}
        labels = {k[7:]: z[k] for k in z.files if k.startswith("label__")}
        log = log_from_arrays(z) if with_log else None
    for name, arr in (*obs.items(), *labels.items()):
        if arr.shape[0] != meta.frames:
            raise DatasetError(f"{path}: field {name!r} has {arr.shape[0]} frames, meta says {meta.frames}")
    return EpisodeData(meta, obs, labels, log)


def load_episode_log(path: str | Path) -> EpisodeLog:
    """Only the simulator-rate log of a shard (npz members decompress lazily: obs and labels are skipped)."""
    read_meta(path)  # the format check, with the file named on failure
    with np.load(Path(path), allow_pickle=False) as z:
        return log_from_arrays(z)


# ----------------------------------------------------------------------------------------------
def shard_key(scenario: str, seed: int, source: str, tag: str = "") -> str:
    """The one name of an episode's shard: `<scenario>__seed<seed>__<source>[-<tag>]` (a tag names a
    later collection round of the same source)."""
    base = f"{scenario}__seed{seed}__{source}"
    return f"{base}-{tag}" if tag else base


def shard_path(root: str | Path, meta_or_key) -> Path:
    key = meta_or_key.key if isinstance(meta_or_key, EpisodeMeta) else str(meta_or_key)
    return Path(root) / "episodes" / f"{key}.npz"


def write_manifest(root: str | Path) -> dict:
    """Rebuild `manifest.json` from the shards present (so it always matches the files)."""
    root = Path(root)
    entries = []
    for path in sorted((root / "episodes").glob("*.npz")):
        meta = read_meta(path)
        entries.append({"file": str(path.relative_to(root)), **{k: v for k, v in asdict(meta).items() if k != "noise"},
                        "noise": meta.noise})
    manifest = {
        "format": FORMAT_VERSION,
        "episodes": entries,
        "frames_by_split": {s: sum(e["frames"] for e in entries if e["split"] == s) for s in SPLITS},
        "episodes_by_split": {s: sum(e["split"] == s for e in entries) for s in SPLITS},
    }
    tmp = root / f".{MANIFEST}.tmp{os.getpid()}"
    tmp.write_text(json.dumps(manifest, indent=1))
    os.replace(tmp, root / MANIFEST)
    return manifest


def read_manifest(root: str | Path) -> dict:
    path = Path(root) / MANIFEST
    if not path.exists():
        raise DatasetError(f"{path}: no manifest; run `sparsead collect --out {root}` first")
    manifest = json.loads(path.read_text())
    if manifest.get("format") != FORMAT_VERSION:
        raise DatasetError(f"{path}: field 'format': expected {FORMAT_VERSION!r}, got {manifest.get('format')!r}")
    return manifest


def episode_files(root: str | Path, splits: Iterable[str] = SPLITS, sources: Iterable[str] = SOURCES,
                  simulators: Iterable[str] | None = None) -> list[Path]:
    root = Path(root)
    splits, sources = set(splits), set(sources)
    bad = splits - set(SPLITS)
    if bad:
        raise DatasetError(f"unknown split(s) {sorted(bad)}; known: {SPLITS}")
    sims = None if simulators is None else set(simulators)
    return [root / e["file"] for e in read_manifest(root)["episodes"]
            if e["split"] in splits and e["source"] in sources and (sims is None or e["simulator"] in sims)]


def load_episodes(root: str | Path, splits: Iterable[str] = SPLITS, sources: Iterable[str] = SOURCES,
                  with_log: bool = False) -> list[EpisodeData]:
    return [load_episode(p, with_log=with_log) for p in episode_files(root, splits, sources)]
