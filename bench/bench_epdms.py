"""Pseudo-simulation cost: NAVSIM v1's PDMS alone against PDMS + v2's EPDMS (`eval.epdms`) on the same plans,
timed interleaved episode by episode in one run, and a check of EPDMS's stop-line rule (TLC) against SUMO's own
red-light flag on logged drives.

    .venv/bin/python bench/bench_epdms.py --data data/rebuild [--every 5] [--tlc]

Plans are constant velocity along the ego's heading at its observed speed, on the expert episodes of the
validation split; the expert's own logged future is scored too (it should score about 1). With `--tlc`, every SUMO training shard (any source) of the grid and intersection families is
replayed through `eval.epdms.red_light_crossings` and compared with the logged `ran_red_light`: per episode,
whether both, only ours or only SUMO's flag a violation, and whether the first ticks agree.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from envs.factory import ego_vehicle_model  # noqa: E402
from envs.shards import episode_files, load_episode  # noqa: E402
from eval.epdms import frame_maps, red_light_crossings  # noqa: E402
from eval.pseudo_sim import score_plans  # noqa: E402
from scenarios.catalog import get_scenario  # noqa: E402


def constant_velocity_plans(episode) -> np.ndarray:
    speed = episode.obs["ego_status"][:, 0].astype(np.float64)
    t = 0.5 * np.arange(1, 7)
    return np.stack([speed[:, None] * t[None], np.zeros((len(speed), 6))], -1)


def cost(data: str, every: int) -> None:
    """Times both on constant-velocity plans, and prints the scores of the expert's own logged future (its
    label `ego_future_xy_m`, the first 6 waypoints) per family: NAVSIM's human agent scores about 0.94."""
    files = episode_files(data, ["val"], ["expert"])[::every]
    pdms_s = both_s = 0.0
    frames = 0
    expert: dict[str, list[tuple[float, float, float]]] = {}
    for path in files:
        ep = load_episode(path, with_log=True)
        ticks = np.asarray(ep.labels["frame_tick"], dtype=np.int64)
        vehicle = ego_vehicle_model(get_scenario(ep.meta.scenario))
        plans = constant_velocity_plans(ep)
        start = time.perf_counter()
        score_plans(ep.log, ticks, plans, vehicle)
        pdms_s += time.perf_counter() - start
        start = time.perf_counter()
        maps = frame_maps(ep.obs, ep.log.ego_boxes[ticks, :3])  # timed: part of EPDMS's cost
        scores = score_plans(ep.log, ticks, plans, vehicle, maps)
        both_s += time.perf_counter() - start
        frames += sum(s is not None for s in scores)
        own = [s for s in score_plans(ep.log, ticks, np.asarray(ep.labels["ego_future_xy_m"])[:, :6], vehicle, maps)
               if s is not None]
        expert.setdefault(ep.meta.family, []).extend(
            (s.pdms, s.extended.epdms, s.extended.epdms_unfiltered) for s in own)
    print(f"{len(files)} episodes, {frames} scored frames: PDMS {1e3 * pdms_s / frames:.1f} ms per frame, "
          f"PDMS + EPDMS {1e3 * both_s / frames:.1f} ms per frame, ratio {both_s / pdms_s:.2f}")
    print("the expert's own logged future as the plan, mean over frames: PDMS / EPDMS / EPDMS without the filter")
    for family, rows in sorted(expert.items()):
        pdms, epdms, raw = np.mean(rows, axis=0)
        print(f"  {family:18s} {len(rows):5d} frames  {pdms:.3f} / {epdms:.3f} / {raw:.3f}")
    pdms, epdms, raw = np.mean([r for rows in expert.values() for r in rows], axis=0)
    print(f"  {'all':18s} {sum(map(len, expert.values())):5d} frames  {pdms:.3f} / {epdms:.3f} / {raw:.3f}")


def tlc_agreement(data: str) -> None:
    counts = {"both": 0, "same first tick": 0, "ours only": 0, "sumo only": 0, "neither": 0}
    for path in episode_files(data, ["train"], simulators=["sumo"]):
        if "grid" not in path.name and "intersection" not in path.name:
            continue
        ep = load_episode(path, with_log=True)
        log = ep.log
        ticks = np.asarray(ep.labels["frame_tick"], dtype=np.int64)
        maps = frame_maps(ep.obs, log.ego_boxes[ticks, :3])
        frame_of_tick = np.searchsorted(ticks, np.arange(log.num_ticks), side="right") - 1
        ours = np.flatnonzero(red_light_crossings(log.ego_boxes[:, :2], log.ego_boxes[:, 2], log.ego_boxes[:, 3],
                                                  [maps[max(int(f), 0)] for f in frame_of_tick]))
        sumo = np.flatnonzero(np.diff(np.concatenate([[0], log.ran_red_light.astype(int)])) > 0)
        key = "both" if len(ours) and len(sumo) else "ours only" if len(ours) else "sumo only" if len(sumo) else "neither"
        counts[key] += 1
        counts["same first tick"] += bool(len(ours) and len(sumo) and ours[0] == sumo[0])
        if key in ("ours only", "sumo only"):
            print(f"  {path.stem}: ours {ours.tolist()} sumo {sumo.tolist()}")
    print("TLC stop-line rule against SUMO's ran_red_light, episodes:", counts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--data", required=True, help="a dataset made by `sparsead collect`")
    parser.add_argument("--every", type=int, default=5, help="time every n-th validation expert episode")
    parser.add_argument("--tlc", action="store_true", help="also check TLC against SUMO's red-light flag")
    args = parser.parse_args()
    cost(args.data, args.every)
    if args.tlc:
        tlc_agreement(args.data)


if __name__ == "__main__":
    main()
