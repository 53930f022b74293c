"""Simulated frames per second (colour + depth + masks + truth written), one process vs both cores.

    .venv/bin/python benchmarks/simulate_speed.py [--robot ur5] [--frames 60] [--workers 1 2]

Each run simulates one recording of ``--frames`` frames plus a 15-pose calibration capture; the figure is
frames (recording + capture) over the rendering time, and the wall time includes planning and process start.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path


def main() -> None:
    from labeler.simulate.recorder import SimulateConfig, simulate

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="ur5")
    ap.add_argument("--frames", type=int, default=60)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for w in args.workers:
            config = SimulateConfig(robot=args.robot, frames=args.frames, seed=args.seed, capture_frames=15,
                                    workers=w, occluder_probability=1.0, second_robot_probability=1.0)
            t0 = time.perf_counter()
            (summary,) = simulate(config, Path(tmp) / f"w{w}")
            wall = time.perf_counter() - t0
            n = args.frames + summary["capture_frames"]
            rows.append((w, n, summary["render_seconds"], wall))
    print(f"robot {args.robot}, {args.frames} frames + 15 capture poses, 512x424 Kinect v2 with distortion, "
          "second robot and people in view")
    print("| processes | frames | render s | frames/s (render) | wall s | frames/s (wall) |")
    print("|---|---|---|---|---|---|")
    for w, n, render, wall in rows:
        print(f"| {w} | {n} | {render:.1f} | {n / render:.2f} | {wall:.1f} | {n / wall:.2f} |")
    if len(rows) > 1:
        print(f"speed-up {rows[0][2] / rows[-1][2]:.2f}x with {rows[-1][0]} processes (render time)")


if __name__ == "__main__":
    main()
