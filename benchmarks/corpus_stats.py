"""What a corpus holds: placements, frames, camera models and resolutions, robots, rooms, clutter, people,
second robots, pedestals, camera distance, robot coverage and joint visibility.

    .venv/bin/python benchmarks/corpus_stats.py DATASET [DATASET ...]
"""

from __future__ import annotations

import argparse
import collections
import json
from pathlib import Path

import numpy as np


def stats(path: Path) -> dict:
    meta = json.loads((path / "dataset.json").read_text())
    sessions = meta["sessions"]
    rows = [json.loads(line) for line in (path / "samples.jsonl").read_text().splitlines() if line.strip()]
    vis = collections.Counter(v for r in rows for v in r["joint_visibility"])
    n_vis = sum(vis.values())
    dist = [s["distance_m"] for s in sessions.values()]
    cover = json.loads((path / "coverage.json").read_text()) if (path / "coverage.json").is_file() else {}
    return {
        "dataset": str(path), "placements": len(sessions), "frames": len(rows),
        "robots": dict(collections.Counter(s["robot"] for s in sessions.values())),
        "camera_models": dict(collections.Counter(s["camera_model"] for s in sessions.values())),
        "resolutions": len({(c["width"], c["height"]) for c in meta["cameras"].values()}),
        "rooms_with_clutter": float(np.mean([len(s["clutter"]) > 0 for s in sessions.values()])),
        "props_per_room_median": float(np.median([len(s["clutter"]) for s in sessions.values()])),
        "rooms_with_a_prop_in_front": float(np.mean([any("(in front)" in c for c in s["clutter"])
                                                     for s in sessions.values()])),
        "on_a_stand": float(np.mean([s["floor_z_m"] < 0 for s in sessions.values()])),
        "with_people": float(np.mean([s["people"] > 0 for s in sessions.values()])),
        "with_second_robot": float(np.mean([s["second_robot"] is not None for s in sessions.values()])),
        "distance_m_p5_50_95": np.percentile(dist, [5, 50, 95]).round(2).tolist(),
        "coverage_p5_50_95": np.percentile(list(cover.values()), [5, 50, 95]).round(4).tolist() if cover else None,
        "joints_visible_occluded_out": [round(vis[k] / n_vis, 4) for k in ("visible", "occluded", "out_of_frame")],
        "frames_with_an_occluded_joint": float(np.mean(["occluded" in r["joint_visibility"] for r in rows])),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("datasets", type=Path, nargs="+")
    args = ap.parse_args()
    for d in args.datasets:
        print(json.dumps(stats(d)))


if __name__ == "__main__":
    main()
