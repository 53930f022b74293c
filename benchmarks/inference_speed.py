"""Estimator speed and memory: forward time per image (batch 1 and 32) at the paper's 256x212 and the CPU
default 128x106, in PyTorch and onnxruntime, peak memory, and training throughput (images/s) of full
training and of transfer with and without the feature cache.

    .venv/bin/python benchmarks/inference_speed.py [--threads 2] [--repeats 30] [--frames 40] [--epochs 4]
                                                   [--skip-train] [--json FILE]
    .venv/bin/python benchmarks/inference_speed.py --device cuda       # the same on a GPU (PyTorch only)

Inference: each (size, runtime) runs in a fresh process; "peak MB" is that process's peak resident memory
(ru_maxrss) and "+model MB" its growth over the process after importing torch/onnxruntime. Times are the
best of three medians of ``--repeats`` passes each (after warm-up; the machine is shared, and a busy
neighbour stalls two-thread runs), divided by the batch size. Goal: <= 13.5 ms per image at
256x212, batch 1 (the paper's GTX 1080 Ti figure).

Training: a simulated UR5 recording (``--frames``), labelled, trained ``--epochs`` epochs at each size
(batch 16); transfer runs start from that model with the same images as the "new" data. Throughput is
the mean of log.csv's images_per_s over the epochs after the first (the first decodes the images or
builds the cache; the cache's build time is reported separately).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GOAL_MS = 13.5
SIZES = ((256, 212), (128, 106))

CHILD = """
import json, resource, sys, tempfile, time
import numpy as np
import torch
size, runtime, repeats, device, threads = {size!r}, {runtime!r}, {repeats!r}, {device!r}, {threads!r}
torch.set_num_threads(threads)
if runtime == "onnxruntime":
    import onnxruntime
base_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
from armsight.estimator.networks.m18 import ModelConfig, MultiObjectiveNet
robots = ["ur10", "ur3", "ur5"]
model = MultiObjectiveNet(ModelConfig(robots, {{r: [f"j{{i}}" for i in range(6)] for r in robots}}, *size)).eval()
dev = torch.device(device)
result = {{}}
if runtime == "torch":
    from armsight.estimator.evaluation.evaluate import forward_ms_per_image
    model.to(dev)
    for b in (1, 32):
        result[f"batch_{{b}}"] = min(forward_ms_per_image(model, b, dev, repeats, warmup=5) for _ in range(3))
else:
    from armsight.estimator.networks.onnx import export_onnx, onnx_session, INPUT_NAME
    with tempfile.TemporaryDirectory() as d:
        path = d + "/m.onnx"
        export_onnx(model, path)
        sess = onnx_session(path, threads)
        for b in (1, 32):
            x = np.random.rand(b, 3, size[1], size[0]).astype(np.float32)
            for _ in range(5):
                sess.run(None, {{INPUT_NAME: x}})
            blocks = []
            for _ in range(3):
                ts = []
                for _ in range(repeats):
                    t = time.perf_counter(); sess.run(None, {{INPUT_NAME: x}}); ts.append(time.perf_counter() - t)
                blocks.append(float(np.median(ts) * 1000 / b))
            result[f"batch_{{b}}"] = min(blocks)
peak_kb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
result["peak_mb"] = peak_kb / 1024
result["model_mb"] = (peak_kb - base_kb) / 1024
result["threads"] = torch.get_num_threads()
print(json.dumps(result))
"""


def run_child(size, runtime: str, repeats: int, device: str, threads: int) -> dict:
    code = CHILD.format(size=tuple(size), runtime=runtime, repeats=repeats, device=device, threads=threads)
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True,
                         env={"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT)})
    if res.returncode != 0:
        raise SystemExit(f"{size} {runtime} failed:\n{res.stderr[-2000:]}")
    return json.loads(res.stdout.strip().splitlines()[-1])


SIM_CHILD = """
import json, numpy as np
from pathlib import Path
from armsight.labeler.labelling import LabelConfig, label_sessions
from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session
tmp = Path({tmp!r})
simulate_session(SimulateConfig(robot="ur5", frames={frames!r}, seed=1), tmp / "sim")
T = np.array(json.loads((tmp / "sim" / "truth.json").read_text())["T_camera_base"])
label_sessions([tmp / "sim" / "session"], [T], tmp / "ds", LabelConfig(workers=1))
"""

TRAIN_CHILD = """
import json, torch
from pathlib import Path
from armsight.estimator.training.config import TrainConfig
from armsight.estimator.training.loop import train
tmp, (w, h), epochs, device = Path({tmp!r}), {size!r}, {epochs!r}, {device!r}
torch.set_num_threads({threads!r})
def steady(log):
    rows = log[1:] or log
    return sum(r["images_per_s"] for r in rows) / len(rows)
common = dict(arch="m18", input_width=w, input_height=h, epochs=epochs, batch_size=16, val_fraction=0.0, device=device)
full = train(TrainConfig([str(tmp / "ds")], str(tmp / f"full{{w}}"), **common))
rows = [{{"size": f"{{w}}x{{h}}", "mode": "full training", "images_per_s": steady(full.log)}}]
for cache in (False, True):
    out = tmp / f"transfer{{w}}{{cache}}"
    r = train(TrainConfig([str(tmp / "ds")], str(out), base_run=str(tmp / f"full{{w}}"), transfer=True,
                          feature_cache=cache, augment=False, **common))
    row = {{"size": f"{{w}}x{{h}}", "mode": "transfer, " + ("cached" if cache else "uncached"),
           "images_per_s": steady(r.log)}}
    meta = torch.load(out / "checkpoint.pt", weights_only=True)["meta"]
    if "feature_cache" in meta:
        fc = meta["feature_cache"]
        row["cache_build_ms_per_image"] = 1000 * fc["build_s"] / fc["images"]
        row["cache_mb_per_image"] = fc["mb"] / fc["images"]
    rows.append(row)
print(json.dumps(rows))
"""


def _python(code: str, what: str) -> str:
    env = {"PATH": "/usr/bin:/bin", "PYTHONPATH": str(ROOT), "PYOPENGL_PLATFORM": "egl"}
    res = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, env=env)
    if res.returncode != 0:
        raise SystemExit(f"{what} failed:\n{res.stderr[-2000:]}")
    return res.stdout


def training_throughput(frames: int, epochs: int, device: str, threads: int) -> list[dict]:
    """Each size trains in a fresh process (after the simulator's own process has gone)."""
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        _python(SIM_CHILD.format(tmp=tmp, frames=frames), "simulate + label")
        print(f"simulated and labelled {frames} frames in {time.perf_counter() - t:.0f} s", flush=True)
        for size in SIZES:
            out = _python(TRAIN_CHILD.format(tmp=tmp, size=tuple(size), epochs=epochs, device=device,
                                             threads=threads),
                          f"training at {size}")
            rows += json.loads(out.strip().splitlines()[-1])
            print(json.dumps(rows[-3:]), flush=True)
    return rows


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--frames", type=int, default=40, help="simulated frames for the training figures")
    ap.add_argument("--epochs", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--threads", type=int, default=2, help="torch / onnxruntime threads (2: both cores)")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--json", type=Path, help="also write the figures here")
    args = ap.parse_args()

    runtimes = ("torch",) if args.device != "cpu" else ("torch", "onnxruntime")
    inference = []
    for size in SIZES:
        for runtime in runtimes:
            r = run_child(size, runtime, args.repeats, args.device, args.threads)
            inference.append({"size": f"{size[0]}x{size[1]}", "runtime": runtime, **r})
            print(json.dumps(inference[-1]), flush=True)
    print(f"\n## Inference ({args.device}, {args.threads} threads; goal <= {GOAL_MS} ms/image at 256x212, "
          "batch 1)\n")
    print("| input | runtime | batch 1 ms/image | batch 32 ms/image | peak MB | +model MB |")
    print("|---|---|---|---|---|---|")
    for r in inference:
        print(f"| {r['size']} | {r['runtime']} | {r['batch_1']:.2f} | {r['batch_32']:.2f} | {r['peak_mb']:.0f} "
              f"| {r['model_mb']:.0f} |")
    training = [] if args.skip_train else training_throughput(args.frames, args.epochs, args.device,
                                                              args.threads)
    if training:
        print(f"\n## Training throughput ({args.device}, {args.threads} threads, batch 16)\n")
        print("| input | mode | images/s | cache build ms/image | cache MB/image |")
        print("|---|---|---|---|---|")
        for r in training:
            build = f"{r['cache_build_ms_per_image']:.1f}" if "cache_build_ms_per_image" in r else "-"
            per_image = f"{r['cache_mb_per_image']:.2f}" if "cache_mb_per_image" in r else "-"
            print(f"| {r['size']} | {r['mode']} | {r['images_per_s']:.1f} | {build} | {per_image} |")
    if args.json:
        args.json.write_text(json.dumps({"inference": inference, "training": training}, indent=2) + "\n")


if __name__ == "__main__":
    main()
