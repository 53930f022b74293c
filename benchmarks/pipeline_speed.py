"""Time of the keypoint arch's whole pipeline per image (batch 1, one CPU thread): stage 1 on the whole
image, stage 2 on the crop, and the lifting (kinematic fit without readings, PnP with them), against the
issue's goal of 25 ms (faster than the Kinect's 30 Hz). The network's forward pass is also timed in
onnxruntime (one thread). The fit is also run as before its stopping rule (``FIT_FTOL`` 1e-8: each
reweighting round to scipy's default tolerance) on the same images, paired by image against the truth, and
warm-started from the previous frame on a simulated UR5 recording (continuous motion, made and labelled once
under ``--sequence-root``).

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
WARM_GOAL_MS = 15.0        # with a recording's warm start
EVALUATE_GOAL_S = 0.2      # armsight evaluate, every mode included, per image


def main() -> None:
    from armsight.estimator.data.datasets import load_datasets
    from armsight.estimator.inference.pipeline import lift, network_keypoints, stage_crop, stage_whole
    from armsight.estimator.networks.checkpoint import load_run
    from armsight.estimator.networks.onnx import export_onnx, onnx_session
    from armsight.labeler.camera import CameraIntrinsics

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("run", type=Path)
    parser.add_argument("dataset", type=Path)
    parser.add_argument("--images", type=int, default=40)
    parser.add_argument("--out", type=Path, default=REPO / "benchmarks" / "results" / "pipeline_speed.json")
    parser.add_argument("--sequence-root", type=Path, default=REPO / "out" / "speed_sequence")
    parser.add_argument("--evaluate-recordings", type=int, default=3,
                        help="time `armsight evaluate` (every mode) on this many recordings of DATASET (0: skip)")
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
    paired = paired_fit(model, frames_truth(items), args.images)
    ms["fit_before_stopping_rule"] = paired.pop("ms_before")
    warm = warm_start(model, sequence_dataset(args.sequence_root))
    ms["fit_warm_start"] = warm.pop("ms_warm")
    ms["fit_cold_on_sequence"] = warm.pop("ms_cold")
    ms["image_only_warm_total"] = {"median": ms["stage1"]["median"] + ms["stage2"]["median"]
                                   + ms["fit_warm_start"]["median"]}
    evaluate = evaluate_time(args.run, args.dataset, args.evaluate_recordings) if args.evaluate_recordings else None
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
              "with_readings_vs_goal": ms["with_readings_total"]["median"] / GOAL_MS,
              "image_only_warm_vs_goal": ms["image_only_warm_total"]["median"] / WARM_GOAL_MS,
              "warm_goal_ms": WARM_GOAL_MS, "fit_paired_against_before": paired, "warm_start": warm,
              "evaluate": evaluate}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(f"pipeline per image, batch 1, 1 thread ({len(frames)} images of {args.dataset}):")
    for k, v in ms.items():
        print(f"  {k:22s} {v['median']:7.1f} ms median" + (f", p90 {v['p90']:.1f}" if "p90" in v else ""))
    print(f"  image only: {result['image_only_vs_goal']:.2f}x the {GOAL_MS:.0f} ms goal; with readings: "
          f"{result['with_readings_vs_goal']:.2f}x; warm-started image only: {result['image_only_warm_vs_goal']:.2f}x "
          f"the {WARM_GOAL_MS:.0f} ms goal")
    print(f"  fit now against before its stopping rule, paired by image ({paired['images']} images): joint error "
          f"{paired['median_diff_cm']:+.2f} cm median [{paired['ci95'][0]:+.2f}, {paired['ci95'][1]:+.2f}]")
    if evaluate:
        print(f"  armsight evaluate, every mode: {evaluate['s_per_image']:.2f} s an image over {evaluate['images']} "
              f"images ({evaluate['s_per_image'] / EVALUATE_GOAL_S:.1f}x the {EVALUATE_GOAL_S} s goal); per mode "
              "(ms an image, median): " + ", ".join(f"{k} {v:.0f}" for k, v in evaluate["mode_ms"].items()))
    print(f"  warm start against cold on the sequence ({warm['images']} frames): joint median "
          f"{warm['joint_median_cm_warm']:.2f} vs {warm['joint_median_cm_cold']:.2f} cm, paired "
          f"{warm['median_diff_cm']:+.2f} [{warm['ci95'][0]:+.2f}, {warm['ci95'][1]:+.2f}]")


def evaluate_time(run: Path, dataset: Path, recordings: int) -> dict:
    """``armsight evaluate`` (every mode, the silhouette step included) on the first ``recordings`` recordings
    of ``dataset``: seconds an image in all, and each pipeline mode's median ms an image (its own share)."""
    from armsight.estimator.data.datasets import load_datasets
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run
    from armsight.labeler.dataset import recordings_subset

    names = sorted(set(load_datasets([dataset]).recordings))[:recordings]
    sessions = {n.rsplit("/", 1)[-1] for n in names}
    with tempfile.TemporaryDirectory() as tmp:
        subset = recordings_subset(dataset, Path(tmp) / "subset", sessions)
        t0 = time.perf_counter()
        metrics = evaluate_run(EvaluateConfig(str(run), [str(subset)], str(Path(tmp) / "report"), overlays=0,
                                              timing_repeats=1))
        seconds = time.perf_counter() - t0
    images = sum(r["images"] for r in metrics["per_recording"])
    modes = {k: v["ms_per_image_median"] for k, v in metrics["pipeline"].items()
             if isinstance(v, dict) and "ms_per_image_median" in v}
    return {"recordings": len(names), "images": images, "seconds": seconds, "s_per_image": seconds / images,
            "goal_s_per_image": EVALUATE_GOAL_S, "mode_ms": modes}


def _bootstrap_ci(diff: np.ndarray, resamples: int = 2000) -> list[float]:
    rng = np.random.default_rng(0)
    meds = [np.median(rng.choice(diff, len(diff))) for _ in range(resamples)]
    return [float(np.percentile(meds, 2.5)), float(np.percentile(meds, 97.5))]


def _joint_error_cm(est, joints_true) -> float:
    n = len(joints_true)
    return float(np.median(np.linalg.norm(est.joints_camera_m[:n] - np.asarray(joints_true), axis=1)) * 100)


def frames_truth(items) -> list:
    from armsight.labeler.camera import CameraIntrinsics

    return [(it.dataset.load_rgb(it.sample), CameraIntrinsics.from_json(it.camera()), it.sample) for it in items]


def paired_fit(model, frames: list, count: int) -> dict:
    """The fit with its stopping rule against before it (FIT_FTOL 1e-8), same images, against the truth."""
    from armsight.estimator.inference import lifting
    from armsight.estimator.inference.pipeline import lift, network_keypoints

    now, before, t_before = [], [], []
    keep = lifting.FIT_FTOL
    for rgb, cam, s in frames[:count]:
        net = network_keypoints(model, rgb, cam)
        if net.robot != s.robot:
            continue
        now.append(_joint_error_cm(lift(net, cam, None, fit=True), s.joints_camera_m))
        lifting.FIT_FTOL = 1e-8
        t0 = time.perf_counter()
        est = lift(net, cam, None, fit=True)
        t_before.append(time.perf_counter() - t0)
        lifting.FIT_FTOL = keep
        before.append(_joint_error_cm(est, s.joints_camera_m))
    diff = np.array(now) - np.array(before)
    return {"images": len(diff), "median_diff_cm": float(np.median(diff)), "ci95": _bootstrap_ci(diff),
            "joint_median_cm_now": float(np.median(now)), "joint_median_cm_before": float(np.median(before)),
            "ms_before": {"median": float(np.median(t_before) * 1000),
                          "p90": float(np.percentile(t_before, 90) * 1000)}}


def sequence_dataset(root: Path) -> Path:
    """A simulated UR5 recording (60 frames of continuous motion) labelled with its true calibration, once."""
    from armsight.labeler.labelling import LabelConfig, label_sessions
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    dataset = root / "dataset"
    if not (dataset / "dataset.json").is_file():
        simulate_session(SimulateConfig(robot="ur5", frames=60, seed=5), root / "ur5", overwrite=True)
        T = np.array(json.loads((root / "ur5" / "truth.json").read_text())["T_camera_base"])
        label_sessions([root / "ur5" / "session"], [T], dataset, LabelConfig(workers=1), overwrite=True)
    return dataset


def warm_start(model, dataset: Path) -> dict:
    """The fit of each frame warm-started from the previous frame's estimate against a cold start, same frames."""
    from armsight.estimator.data.datasets import load_datasets
    from armsight.estimator.inference.pipeline import lift, network_keypoints

    data = load_datasets([dataset])
    frames = frames_truth(data.items)
    cold, warm, t_cold, t_warm, previous = [], [], [], [], None
    for rgb, cam, s in frames:
        net = network_keypoints(model, rgb, cam)
        t0 = time.perf_counter()
        a = lift(net, cam, None, fit=True)
        t1 = time.perf_counter()
        b = lift(net, cam, None, fit=True, start=previous)
        t2 = time.perf_counter()
        previous = b
        if previous.robot != s.robot:
            continue
        t_cold.append(t1 - t0)
        t_warm.append(t2 - t1)
        cold.append(_joint_error_cm(a, s.joints_camera_m))
        warm.append(_joint_error_cm(b, s.joints_camera_m))
    diff = np.array(warm) - np.array(cold)
    return {"images": len(diff), "dataset": str(dataset), "median_diff_cm": float(np.median(diff)),
            "ci95": _bootstrap_ci(diff), "joint_median_cm_warm": float(np.median(warm)),
            "joint_median_cm_cold": float(np.median(cold)),
            "ms_warm": {"median": float(np.median(t_warm) * 1000), "p90": float(np.percentile(t_warm, 90) * 1000)},
            "ms_cold": {"median": float(np.median(t_cold) * 1000), "p90": float(np.percentile(t_cold, 90) * 1000)}}


if __name__ == "__main__":
    main()
