"""Corpus frames per second on the local engine (worker processes) and on Ray (a Ray instance started on this
machine) with 1 and 2 workers, and what a task costs beyond its own work, in one run so the ratios are
measured, not remembered.

    .venv/bin/python benchmarks/scale.py [--placements 8] [--frames 2] [--max-side 320] [--workers 1 2]
                                         [--dispatch-tasks 200] [--out benchmarks/results/scale]

Per engine and worker count: ``make_corpus`` of ``--placements`` x ``--frames`` frames (one placement per task),
wall time from the call (process or Ray worker start and renderer building included; the Ray instance's own
start is timed apart), frames/s over it, and steady frames/s (frames after the first placement came back, over
the time since). Ray also runs the same corpus a second time on the same instance (``warm``: its workers keep
their renderers), which is what a long run sees once its workers are up. Every run's dataset must be the local
run's, byte for byte (checked).

Overhead per task: (wall x workers - the tasks' own seconds) / tasks: process start, renderer building,
dispatch and idle tails, spread over the tasks. Dispatch: ``--dispatch-tasks`` no-op tasks through each engine
(``abs`` of a number), (time of N - time of 1) / (N - 1).

Writes ``scale.json`` under ``--out`` and prints the tables.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import platform
import tempfile
import time
from pathlib import Path


def files(folder: Path) -> dict[str, bytes]:
    """Every file's bytes; dataset.json without ``corpus_config.workers`` (the one thing the worker count
    changes)."""
    found = {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}
    meta = json.loads(found["dataset.json"])
    del meta["corpus_config"]["workers"]
    found["dataset.json"] = json.dumps(meta, sort_keys=True).encode()
    return found


def corpus_run(config, out: Path, engine, label: str, workers: int, reference: Path | None) -> dict:
    from armsight.labeler.simulate.corpus import make_corpus

    stamps = []
    t0 = time.perf_counter()
    summary = make_corpus(config, out, engine=engine, progress=lambda d, t: stamps.append((time.perf_counter(), d)))
    wall = time.perf_counter() - t0
    (t_first, n_first) = stamps[0]
    steady = (summary["frames"] - n_first) / max(stamps[-1][0] - t_first, 1e-9) if len(stamps) > 1 else None
    tasks = summary["placements"]
    same = None if reference is None else files(reference) == files(out)
    return {"engine": summary["engine"], "run": label, "workers": workers, "frames": summary["frames"],
            "tasks": tasks, "wall_s": wall, "frames_per_s": summary["frames"] / wall, "steady_frames_per_s": steady,
            "task_s": summary["render_s"], "overhead_per_task_s": (wall * workers - summary["render_s"]) / tasks,
            "retried": summary["retried"], "same_bytes_as_local": same}


def dispatch(runner, n: int) -> dict:
    """Seconds per no-op task through ``runner.map`` (differential: N tasks against 1)."""
    def timed(k: int) -> float:
        t0 = time.perf_counter()
        got = dict(runner.map(abs, [-j for j in range(k)]))
        assert got == {j: j for j in range(k)}
        return time.perf_counter() - t0

    timed(1)                      # warm-up (imports, a Ray worker's start)
    one, many = timed(1), timed(n)
    return {"tasks": n, "one_s": one, "n_s": many, "per_task_ms": 1000 * (many - one) / (n - 1)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--placements", type=int, default=8)
    ap.add_argument("--frames", type=int, default=2)
    ap.add_argument("--max-side", type=int, default=320)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--dispatch-tasks", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path("benchmarks/results/scale"))
    ap.add_argument("--note", default="", help="how the machine was loaded, recorded in the JSON")
    args = ap.parse_args()

    import ray

    from armsight.labeler.dataset import atomic_file
    from armsight.labeler.engine import EngineConfig, LocalPool, open_engine
    from armsight.labeler.simulate.corpus import CorpusConfig

    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    load_before = os.getloadavg()
    runs, dispatch_rows, ray_init = [], {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        reference = None
        for w in args.workers:
            config = CorpusConfig(placements=args.placements, frames=args.frames, seed=args.seed,
                                  max_side_px=args.max_side, workers=w)
            out = tmp / f"local_{w}"
            runs.append(corpus_run(config, out, EngineConfig(), "cold", w, reference))
            reference = reference or out
            dispatch_rows[f"local_{w}"] = dispatch(LocalPool(w), args.dispatch_tasks)
        for w in args.workers:
            config = CorpusConfig(placements=args.placements, frames=args.frames, seed=args.seed,
                                  max_side_px=args.max_side, workers=w)
            t0 = time.perf_counter()
            with open_engine(EngineConfig("ray"), cpus=w) as cluster:
                ray_init[w] = time.perf_counter() - t0
                for label in ("cold", "warm"):
                    runs.append(corpus_run(config, tmp / f"ray_{w}_{label}", EngineConfig("ray"), label, w, reference))
                dispatch_rows[f"ray_{w}"] = dispatch(cluster, args.dispatch_tasks)
    load_after = os.getloadavg()

    def fps(engine, w, label="cold"):
        return next(r["frames_per_s"] for r in runs if (r["engine"], r["workers"], r["run"]) == (engine, w, label))

    ratios = {}
    for w in args.workers:
        ratios[f"ray_cold/local, {w} workers"] = fps("ray", w) / fps("local", w)
        ratios[f"ray_warm/local, {w} workers"] = fps("ray", w, "warm") / fps("local", w)
        ratios[f"dispatch ray/local, {w} workers"] = (dispatch_rows[f"ray_{w}"]["per_task_ms"]
                                                      / dispatch_rows[f"local_{w}"]["per_task_ms"])
    if len(args.workers) > 1:
        lo, hi = min(args.workers), max(args.workers)
        for engine, label in (("local", "cold"), ("ray", "cold"), ("ray", "warm")):
            ratios[f"{engine} {label}: {hi} workers/{lo}"] = fps(engine, hi, label) / fps(engine, lo, label)

    result = {
        "config": {"placements": args.placements, "frames": args.frames, "max_side_px": args.max_side,
                   "seed": args.seed, "robots": "ur3, ur5, ur10", "dispatch_tasks": args.dispatch_tasks},
        "machine": {"cpus": os.cpu_count(), "python": platform.python_version(), "ray": ray.__version__,
                    "load_average_before": load_before, "load_average_after": load_after, "note": args.note},
        "ray_init_s": {str(w): s for w, s in ray_init.items()},
        "runs": runs, "dispatch": dispatch_rows, "ratios": ratios,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.out / "scale.json") as path:
        path.write_text(json.dumps(result, indent=2) + "\n")

    print(f"corpus: {args.placements} placements x {args.frames} frames, up to {args.max_side} px, one placement "
          f"per task; {os.cpu_count()} cores, load average {load_before[0]:.1f} before, {load_after[0]:.1f} after")
    print("| engine | workers | run | frames | wall s | frames/s | steady frames/s | task s | overhead/task s "
          "| same bytes |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in runs:
        steady = "-" if r["steady_frames_per_s"] is None else f"{r['steady_frames_per_s']:.2f}"
        print(f"| {r['engine']} | {r['workers']} | {r['run']} | {r['frames']} | {r['wall_s']:.1f} "
              f"| {r['frames_per_s']:.2f} | {steady} | {r['task_s']:.1f} | {r['overhead_per_task_s']:.2f} "
              f"| {'-' if r['same_bytes_as_local'] is None else r['same_bytes_as_local']} |")
    print("Ray instance start (s): " + ", ".join(f"{w} CPUs {s:.1f}" for w, s in ray_init.items()))
    print("| dispatch | tasks | ms per no-op task |")
    print("|---|---|---|")
    for name, d in dispatch_rows.items():
        print(f"| {name} | {d['tasks']} | {d['per_task_ms']:.2f} |")
    for name, value in ratios.items():
        print(f"{name}: {value:.2f}x")
    print(f"wrote {args.out / 'scale.json'}")
    if not all(r["same_bytes_as_local"] in (None, True) for r in runs):
        raise SystemExit("a run's dataset differs from the local engine's")


if __name__ == "__main__":
    logging.getLogger("ray").setLevel(logging.ERROR)
    main()
