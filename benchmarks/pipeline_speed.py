"""Time of the keypoint arch's whole pipeline per image (batch 1, one CPU thread): stage 1 on the whole
image, stage 2 on the crop, and the lifting (kinematic fit without readings, PnP with them), against the
issue's goal of 25 ms (faster than the Kinect's 30 Hz). The network's forward pass is also timed in
onnxruntime (one thread).

    .venv/bin/python benchmarks/pipeline_speed.py RUN_DIR DATASET [--images 40]

Prints a table and writes ``benchmarks/results/pipeline_speed.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import torch  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
GOAL_MS = 25.0


def main() -> None:
    from armsight.estimator.checkpoint import load_run
    from armsight.estimator.data import load_datasets
    from armsight.estimator.onnx import export_onnx, onnx_session
    from armsight.estimator.pipeline import lift, network_keypoints, stage_crop, stage_whole
    from armsight.labeler.camera import CameraIntrinsics

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--images", type=int, default=40)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "pipeline_speed.json")
    args = parser.parse_args()
    torch.set_num_threads(1)
    model, _ = load_run(args.run)
    data = load_datasets([args.dataset])
    items = data.items[:: max(1, len(data.items) // args.images)][: args.images]
    frames = [(it.dataset.load_rgb(it.sample), CameraIntrinsics.from_json(it.camera()), it.sample.q) for it in items]
    t = {k: [] for k in ("stage1", "stage2", "fit", "readings_rigid", "image_only_total", "with_readings_total")}
    for rgb, cam, q in frames[:3]:                       # warm-up
        lift(network_keypoints(model, rgb, cam), cam, None)
    for rgb, cam, q in frames:
        t0 = time.perf_counter()
        first = stage_whole(model, rgb, cam)
        t1 = time.perf_counter()
        stage_crop(model, rgb, cam, first)
        t2 = time.perf_counter()
        net = network_keypoints(model, rgb, cam)
        t3 = time.perf_counter()
        lift(net, cam, None, fit=True)
        t4 = time.perf_counter()
        lift(net, cam, np.asarray(q, float) if q else None, fit=False)
        t5 = time.perf_counter()
        t["stage1"].append(t1 - t0)
        t["stage2"].append(t2 - t1)
        t["fit"].append(t4 - t3)
        t["readings_rigid"].append(t5 - t4)
        t["image_only_total"].append(t1 - t0 + t2 - t1 + t4 - t3)
        t["with_readings_total"].append(t1 - t0 + t2 - t1 + t5 - t4)
    ms = {k: {"median": float(np.median(v) * 1000), "p90": float(np.percentile(v, 90) * 1000)} for k, v in t.items()}
    # onnxruntime: the network's forward pass alone
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "m.onnx"
        export_onnx(model, path)
        session = onnx_session(path, threads=1)
        cfg = model.config
        x = np.random.default_rng(0).random((1, 3, cfg.input_height, cfg.input_width), dtype=np.float32)
        feeds = {"image": x, "K_input": np.eye(3, dtype=np.float32)[None]}
        for _ in range(3):
            session.run(None, feeds)
        times = []
        for _ in range(30):
            s = time.perf_counter()
            session.run(None, feeds)
            times.append(time.perf_counter() - s)
        x_t = torch.from_numpy(x)
        torch_times = []
        with torch.no_grad():
            for _ in range(30):
                s = time.perf_counter()
                model.raw(x_t)
                torch_times.append(time.perf_counter() - s)
    ms["forward_onnxruntime"] = {"median": float(np.median(times) * 1000)}
    ms["forward_torch"] = {"median": float(np.median(torch_times) * 1000)}
    result = {"run": str(args.run), "dataset": str(args.dataset), "images": len(frames), "threads": 1,
              "input_size": [model.config.input_width, model.config.input_height], "ms": ms, "goal_ms": GOAL_MS,
              "image_only_vs_goal": ms["image_only_total"]["median"] / GOAL_MS,
              "with_readings_vs_goal": ms["with_readings_total"]["median"] / GOAL_MS}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"pipeline per image, batch 1, 1 thread ({len(frames)} images of {args.dataset}):")
    for k, v in ms.items():
        print(f"  {k:22s} {v['median']:7.1f} ms median" + (f", p90 {v['p90']:.1f}" if "p90" in v else ""))
    print(f"  image only: {result['image_only_vs_goal']:.2f}x the {GOAL_MS:.0f} ms goal; with readings: "
          f"{result['with_readings_vs_goal']:.2f}x")


if __name__ == "__main__":
    main()
