"""Labelling speed at 512x424 (Kinect v2): frames/s per robot, render backend and mesh set, and where the
time goes (kinematics / render / occlusion / file I/O), using both cores (2 worker processes).

    .venv/bin/python benchmarks/label_speed.py [--frames 120]

Each configuration runs in a fresh process (the OpenGL platform is process-wide). "steady" excludes the
worker start-up (process spawn, model and mesh loading), "wall" includes it. Goal: >= 30 frames/s.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_FPS = 30.0


def run_one(session: Path, calib: Path, backend: str, mesh_set: str, workers: int) -> dict:
    code = f"""
import json, sys, tempfile, numpy as np
from pathlib import Path
from armsight.labeler.labelling import LabelConfig, label_sessions
from armsight.labeler.calibration.result import load_calibration
T = load_calibration({str(calib)!r}).T_camera_base
with tempfile.TemporaryDirectory() as d:
    st = label_sessions([Path({str(session)!r})], [T], Path(d) / "ds",
                        LabelConfig(mesh_set={mesh_set!r}, backend={backend!r}, workers={workers}))
print(json.dumps({{"frames": st.frames, "wall_s": st.wall_s, "seconds": st.seconds}}))
"""
    env = {"PYOPENGL_PLATFORM": backend, "PATH": "/usr/bin:/bin",
           **({"LP_NUM_THREADS": os.environ["LP_NUM_THREADS"]} if "LP_NUM_THREADS" in os.environ else {})}
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise SystemExit(f"{backend}/{mesh_set} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=120)
    ap.add_argument("--robots", default="ur5,iiwa")
    ap.add_argument("--backends", default="egl,osmesa")
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for robot in args.robots.split(","):
            sim = Path(tmp) / robot
            simulate_session(SimulateConfig(robot, args.frames, seed=1), sim)
            for backend in args.backends.split(","):
                for mesh_set in ("visual", "collision"):
                    r = run_one(sim / "session", sim / "calibration_true.json", backend, mesh_set, args.workers)
                    busy = sum(r["seconds"].values())
                    steady = r["frames"] / (busy / args.workers)
                    split = {k: 1000 * v / r["frames"] for k, v in r["seconds"].items()}
                    rows.append((robot, backend, mesh_set, r["frames"] / r["wall_s"], steady, split))
                    print(f"{robot:5s} {backend:6s} {mesh_set:9s} wall {rows[-1][3]:6.1f} fps  steady "
                          f"{steady:6.1f} fps  ({steady / GOAL_FPS:.2f}x goal)  per frame ms: "
                          + "  ".join(f"{k} {v:.1f}" for k, v in split.items()), flush=True)
    best = max(rows, key=lambda r: r[4])
    print(f"\nbest steady: {best[0]} {best[1]} {best[2]} {best[4]:.1f} frames/s = {best[4] / GOAL_FPS:.2f}x the "
          f"{GOAL_FPS:.0f} frames/s goal ({args.workers} workers, {args.frames} frames)")


if __name__ == "__main__":
    main()
