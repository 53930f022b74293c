"""Labelling speed at 512x424 (Kinect v2): frames/s per robot, render backend, mesh set and mesh fraction
(``label --mesh-fraction``: 1 = the files' meshes, the default; 0.5 decimated to half), and where the time
goes (kinematics / render / occlusion / file I/O), using both cores (2 worker processes). Writes
results/label_speed/label_speed.json.

    .venv/bin/python benchmarks/label_speed.py [--frames 240] [--robots ur5,iiwa] [--backends egl,osmesa]

Each configuration runs in a fresh process (the OpenGL platform is process-wide). "steady" excludes the
worker start-up (process spawn, model and mesh loading, decimation), "wall" includes it. Goal: >= 60 frames/s
steady (twice the Kinect's 30 Hz), the default configuration (EGL, visual meshes, fraction 1).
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
GOAL_FPS = 60.0
OUT = ROOT / "benchmarks" / "results" / "label_speed" / "label_speed.json"


def run_one(session: Path, calib: Path, backend: str, mesh_set: str, fraction: float, workers: int) -> dict:
    code = f"""
import json, sys, tempfile, numpy as np
from pathlib import Path
from armsight.labeler.labelling import LabelConfig, label_sessions
from armsight.labeler.calibration.result import load_calibration
T = load_calibration({str(calib)!r}).T_camera_base
with tempfile.TemporaryDirectory() as d:
    st = label_sessions([Path({str(session)!r})], [T], Path(d) / "ds",
                        LabelConfig(mesh_set={mesh_set!r}, mesh_fraction={fraction!r}, backend={backend!r},
                                    workers={workers}))
print(json.dumps({{"frames": st.frames, "wall_s": st.wall_s, "seconds": st.seconds}}))
"""
    env = {"PYOPENGL_PLATFORM": backend, "PATH": "/usr/bin:/bin",
           **{k: os.environ[k] for k in ("LP_NUM_THREADS", "PYTHONPATH") if k in os.environ}}
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise SystemExit(f"{backend}/{mesh_set}/{fraction} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def _without_out(argv: list[str]) -> list[str]:
    """The command line as it reproduces the figures: without where they were written."""
    out, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--out":
            skip = True
        elif not a.startswith("--out="):
            out.append(a)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=240)
    ap.add_argument("--robots", default="ur5,iiwa")
    ap.add_argument("--backends", default="egl,osmesa")
    ap.add_argument("--mesh-sets", default="visual,collision")
    ap.add_argument("--fractions", default="1.0,0.5")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, default=OUT)
    args = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    from armsight.labeler.labelling import LabelConfig
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    default = ("egl", "visual", LabelConfig().mesh_fraction)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for robot in args.robots.split(","):
            sim = Path(tmp) / robot
            simulate_session(SimulateConfig(robot, args.frames, seed=1), sim)
            for backend in args.backends.split(","):
                for mesh_set in args.mesh_sets.split(","):
                    for fraction in (float(f) for f in args.fractions.split(",")):
                        r = run_one(sim / "session", sim / "calibration_true.json", backend, mesh_set, fraction,
                                    args.workers)
                        busy = sum(r["seconds"].values())
                        steady = r["frames"] / (busy / args.workers)
                        split = {k: 1000 * v / r["frames"] for k, v in r["seconds"].items()}
                        rows.append({"robot": robot, "backend": backend, "mesh_set": mesh_set,
                                     "mesh_fraction": fraction, "wall_fps": r["frames"] / r["wall_s"],
                                     "steady_fps": steady, "steady_over_goal": steady / GOAL_FPS,
                                     "ms_per_frame": split, "default": (backend, mesh_set, fraction) == default})
                        ms = "  ".join(f"{k} {v:.1f}" for k, v in split.items())
                        print(f"{robot:5s} {backend:6s} {mesh_set:9s} x{fraction:<4.2f} wall "
                              f"{rows[-1]['wall_fps']:6.1f} fps  steady {steady:6.1f} fps  "
                              f"({steady / GOAL_FPS:.2f}x goal)  per frame ms: {ms}", flush=True)
    for row in rows:
        if row["default"]:
            print(f"default ({row['robot']}, egl, visual, fraction {row['mesh_fraction']}): steady "
                  f"{row['steady_fps']:.1f} frames/s = {row['steady_over_goal']:.2f}x the {GOAL_FPS:.0f} frames/s goal")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp_out = args.out.with_suffix(".json.tmp")
    tmp_out.write_text(json.dumps({"goal_fps": GOAL_FPS, "frames": args.frames, "workers": args.workers,
                                   "command": " ".join(["benchmarks/label_speed.py", *_without_out(sys.argv[1:])]),
                                   "rows": rows}, indent=1) + "\n")
    os.replace(tmp_out, args.out)


if __name__ == "__main__":
    main()
