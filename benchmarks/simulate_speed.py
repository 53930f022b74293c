"""Simulated frames per second: the recording simulator (``armsight simulate``: colour + depth + masks +
truth + capture) and the corpus simulator (``armsight simulate-corpus``: colour + mask + keypoints), on this
machine's cores, in one run so the ratio is measured, not remembered.

    .venv/bin/python benchmarks/simulate_speed.py [--frames 60] [--workers 1 2] [--placements 40] [--skip-recording]

Recording mode: one recording of ``--frames`` frames plus a 15-pose calibration capture per worker count;
frames (recording + capture) over the rendering time, and over the wall time (planning, process start).
Corpus mode: ``--placements`` x ``--corpus-frames`` frames with 2 processes; frames over the wall time
(including process start and model loading), and steady (frames after the first placement came back, over
the time since).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def recording_rows(args, tmp: Path) -> list[tuple]:
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate

    rows = []
    for w in args.workers:
        config = SimulateConfig(robot=args.robot, frames=args.frames, seed=args.seed, capture_frames=15,
                                workers=w, occluder_probability=1.0, second_robot_probability=1.0)
        t0 = time.perf_counter()
        (summary,) = simulate(config, tmp / f"w{w}")
        wall = time.perf_counter() - t0
        n = args.frames + summary["capture_frames"]
        rows.append((w, n, summary["render_seconds"], wall))
    return rows


def corpus_row(args, tmp: Path) -> dict:
    from armsight.labeler.simulate.corpus import CorpusConfig, make_corpus

    stamps = []
    config = CorpusConfig(placements=args.placements, frames=args.corpus_frames, seed=args.seed, workers=2)
    t0 = time.perf_counter()
    summary = make_corpus(config, tmp / "corpus", progress=lambda d, t: stamps.append((time.perf_counter(), d)))
    wall = time.perf_counter() - t0
    (t_first, n_first) = stamps[0]
    steady = (summary["frames"] - n_first) / max(stamps[-1][0] - t_first, 1e-9)
    return {**summary, "wall_s": wall, "wall_fps": summary["frames"] / wall, "steady_fps": steady}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--placements", type=int, default=40)
    ap.add_argument("--corpus-frames", type=int, default=10)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--skip-recording", action="store_true", help="corpus mode only (no ratio)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        rows = [] if args.skip_recording else recording_rows(args, Path(tmp))
        corpus = corpus_row(args, Path(tmp))
    if rows:
        print(f"recording mode: robot {args.robot}, {args.frames} frames + 15 capture poses, 512x424 Kinect v2 "
              "with distortion, second robot and people in view")
        print("| processes | frames | render s | frames/s (render) | wall s | frames/s (wall) |")
        print("|---|---|---|---|---|---|")
        for w, n, render, wall in rows:
            print(f"| {w} | {n} | {render:.1f} | {n / render:.2f} | {wall:.1f} | {n / wall:.2f} |")
    print(f"\ncorpus mode: UR3/UR5/UR10, {corpus['placements']} placements x {args.corpus_frames} frames, "
          f"camera models {', '.join(corpus['camera_models'])}, up to 640 px, room + clutter + shadows, 2 processes")
    print("| frames | wall s | frames/s (wall) | frames/s (steady) | goal | steady / goal |")
    print("|---|---|---|---|---|---|")
    print(f"| {corpus['frames']} | {corpus['wall_s']:.1f} | {corpus['wall_fps']:.2f} | {corpus['steady_fps']:.2f} "
          f"| 12 | {corpus['steady_fps'] / 12:.2f} |")
    if rows:
        best = max(rows, key=lambda r: r[1] / r[3])
        print(f"corpus (steady) / recording mode ({best[0]} processes, wall): "
              f"{corpus['steady_fps'] / (best[1] / best[3]):.2f}x")


if __name__ == "__main__":
    main()
