"""``armsight evaluate RUN_DIR DATASET --report DIR``: the figures of metrics.py, plots, overlays, report.md.

It runs the same ``validate`` the training loop uses, over every sample of the given datasets, and scores
the predict-the-mean baseline on the same images with the same functions: the run's training mean where
the checkpoint holds one, else the evaluation set's own mean, labelled as the optimistic baseline it is.
Figures come pooled over all images, per recording, as the median over recordings with a 95 % bootstrap
interval, per camera model and per distance bin. ``protocol`` says whether the evaluated recordings are
disjoint from the run's training recordings.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.dataset import atomic_folder
from armsight.labeler.errors import InputError

from ..data.baseline import HELD_OUT, NOT_HELD_OUT, TEST_SET_MEAN, UNKNOWN, Baseline
from ..data.datasets import (
    ArmDataset,
    LoadedData,
    WarnOnce,
    baseline_from_items,
    image_contexts,
    load_datasets,
    same_recording,
    warn_sizes,
)
from ..inference.overlays import draw_overlay, write_png
from ..inference.recording_pose import FrameKeypoints
from ..networks.checkpoint import load_run
from ..networks.device import resolve_device
from ..networks.keypoint_model import KeypointEstimator
from ..networks.losses import LossWeights
from ..networks.m18 import MultiObjectiveNet
from .joint_readings import lifted_scores
from .metrics import (
    DISTANCE_BINS,
    FIGURES,
    PAPER_TABLE_II,
    PERCENT_FIGURES,
    across_recordings,
    figures_of,
    grouped,
    summarise,
    true_T_camera_base,
)
from .report import markdown_report, plot_error_cdf, plot_per_joint_errors
from .validation import Batches, model_outputs, validate


@dataclass
class EvaluateConfig:
    """Options of ``armsight evaluate``."""

    run: str
    datasets: list[str]
    report: str
    batch_size: int = 16
    overlays: int = 12            # overlay images written (spread over the dataset)
    timing_repeats: int = 20      # forward passes timed per batch size
    device: str = "auto"
    refine: bool = True           # keypoint arch: the pipeline's crop stage
    silhouette: bool = True       # keypoint arch: align each recording's pose to the masks (about 1 min a recording)
    silhouette_scale: float = 0.5  # the silhouette step's render scale (silhouette.STEP's; 1.0: the camera's, ~2x time)
    data_source: str | None = None  # what the datasets are, for the report (e.g. the real protocol's photos)
    own_mean_baseline: bool = False  # also score the evaluated frames' own mean pose and mask (optimistic:
                                     # it knows them; the real protocol's, whose frames share one camera)


@torch.no_grad()
def forward_ms_per_image(model: MultiObjectiveNet, batch: int, device: torch.device, repeats: int = 20,
                         warmup: int = 3) -> float:
    """Median wall time of one forward pass divided by the batch size (ms per image)."""
    cfg = model.config
    x = torch.rand(batch, 3, cfg.input_height, cfg.input_width, device=device)
    model.eval()
    times = []
    for i in range(warmup + repeats):
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        t = time.perf_counter()
        model.raw(x) if isinstance(model, KeypointEstimator) else model(x)
        if device.type == "cuda":
            torch.cuda.synchronize(device)
        if i >= warmup:
            times.append(time.perf_counter() - t)
    return float(np.median(times) * 1000.0 / batch)


def check_robots(model: MultiObjectiveNet, data: LoadedData, run: object) -> None:
    """The dataset's robots must be ones the model knows, with the same joint counts."""
    cfg = model.config
    for robot, joints in data.robots.items():
        if robot not in cfg.joint_names:
            known = ", ".join(f"{r} ({cfg.dof(r)} joints)" for r in cfg.robots)
            raise InputError(f"dataset robot '{robot}' ({len(joints)} joints) is not one of the model's robots "
                             f"[{known}]", path=run)
        if cfg.dof(robot) != len(joints):
            raise InputError(f"the model has {cfg.dof(robot)} joints for '{robot}', the dataset has {len(joints)}",
                             path=run)


def evaluation_protocol(meta: dict, evaluated: list[dict]) -> tuple[str, list[str]]:
    """(protocol, evaluated recordings the run trained on): held-out only when disjoint from the
    checkpoint's training recordings; unknown when it lists none (e.g. older or weights-only checkpoints)."""
    train = meta.get("train_recordings")
    if train is None and meta.get("train_sessions") is not None:
        train = [{"name": n, "session": n} for n in meta["train_sessions"]]
    if train is None:
        return UNKNOWN, []
    overlap = [r["name"] for r in evaluated if any(same_recording(r, t) for t in train)]
    return (NOT_HELD_OUT if overlap else HELD_OUT), overlap


def json_safe(value):
    """NaN and infinities as null (metrics.json stays standard JSON)."""
    if isinstance(value, float):
        return value if np.isfinite(value) else None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def evaluate_run(config: EvaluateConfig, overwrite: bool = False, warn=None, progress=None) -> dict:
    """Evaluate a run on datasets; writes the report folder atomically and returns metrics.json's content."""
    warn_once = WarnOnce(warn)
    report = Path(config.report)
    if report.exists() and not overwrite:
        raise InputError("report folder already exists (use $overwrite to replace it)", path=report)
    device = resolve_device(config.device)
    model, meta = load_run(config.run, device)
    data = load_datasets(config.datasets)
    check_robots(model, data, config.run)
    warn_sizes(meta, data.image_sizes, warn_once)
    cfg = model.config
    size = (cfg.input_width, cfg.input_height)
    keypoint = getattr(model, "arch", "m18") == "keypoint"
    dataset = ArmDataset(data.items, cfg.robots, cfg.n_joints, size, None,
                         reach_m=cfg.reach_m if keypoint else None)
    n = len(dataset)
    batches = [list(range(i, min(n, i + config.batch_size))) for i in range(0, n, config.batch_size)]

    def counted():
        for k, b in enumerate(Batches(dataset, device)(batches)):
            if progress:
                progress(min(n, (k + 1) * config.batch_size), n)
            yield b

    if meta.get("baseline"):
        baseline = Baseline.from_state(meta["baseline"])
    else:
        baseline = baseline_from_items(data.items, cfg.robots, cfg.n_joints, size, TEST_SET_MEAN)
    contexts = image_contexts(data)
    acc = validate(model, counted(), cfg.robots, LossWeights(), contexts=contexts, baseline=baseline,
                   keep_predictions=True)
    metrics = {"figures": "the top level: the network's stage 1 (whole image, no crop, no fit); pipeline.<mode>: "
                          "each mode of the whole pipeline, pipeline.kinematic_fit what predict writes by default",
               **acc.summary()}
    metrics.update(recording_figures(acc, baseline))
    if config.own_mean_baseline:
        own = baseline_from_items(data.items, cfg.robots, cfg.n_joints, size, TEST_SET_MEAN)
        own_acc = validate(model, Batches(dataset, device)(batches), cfg.robots, LossWeights(), contexts=contexts,
                           baseline=own)
        metrics["own_mean_baseline"] = {"source": TEST_SET_MEAN, **figures_of(own_acc.baseline_summary())}
    if keypoint:
        metrics["pipeline"] = pipeline_figures(model, data, contexts, config.refine,
                                               progress=progress, silhouette=config.silhouette,
                                               silhouette_scale=config.silhouette_scale)
        metrics["with_joint_readings"] = metrics["pipeline"].pop("with_joint_readings", None)
    else:
        metrics["with_joint_readings"] = joint_reading_figures(acc, data, contexts, cfg.robots)
    metrics["arch"] = getattr(model, "arch", "m18")
    metrics["protocol"], overlap = evaluation_protocol(meta, data.recording_refs())
    if config.data_source:
        metrics["data_source"] = config.data_source
    metrics["protocol_detail"] = {"evaluated_recordings": [r["name"] for r in data.recording_refs()],
                                  "training_recordings_evaluated": overlap,
                                  "run_val_split": meta.get("val_split", UNKNOWN),
                                  "run_train_recordings": meta.get("train_sessions")}
    metrics["per_image"] = [{"id": dataset.items[s.index].sample.id, "recording": s.recording,
                             "add_mm": s.add_m * 1000.0, "base_error_cm": 100.0 * s.base_error_m,
                             "mask_iou": s.mask_iou, "baseline_add_mm": b.add_m * 1000.0,
                             "baseline_mask_iou": b.mask_iou}
                            for s, b in zip(acc.scores, acc.baseline_scores)]
    metrics["forward_ms_per_image"] = {f"batch_{b}": forward_ms_per_image(model, b, device, config.timing_repeats)
                                       for b in (1, 32)}
    metrics.update({"run": str(config.run), "datasets": [str(d) for d in config.datasets], "device": str(device),
                    "input_size": list(size), "robots": cfg.robots, "config": asdict(config)})
    overlay_idx = sorted(set(np.linspace(0, n - 1, min(config.overlays, n)).round().astype(int).tolist())) \
        if config.overlays > 0 else []
    metrics["overlays"] = len(overlay_idx)
    metrics = json_safe(metrics)
    with atomic_folder(report, overwrite=overwrite) as tmp:
        (tmp / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
        (tmp / "report.md").write_text(markdown_report(metrics))
        plot_per_joint_errors(metrics["joint_error_per_joint"], tmp / "per_joint_error.png")
        plot_error_cdf(acc.add_mm(), np.concatenate(acc.joint_errors_m) * 100.0,
                       np.array(acc.base_errors_m) * 100.0, tmp / "error_cdf.png")
        _write_overlays(model, dataset, overlay_idx, device, tmp / "overlays")
        from .report_html import write_html_report

        write_html_report(tmp / "report.html", labels=FIGURES, percent=PERCENT_FIGURES, paper=PAPER_TABLE_II)
    return metrics


def joint_reading_figures(acc, data: LoadedData, contexts, robots: list[str]) -> dict | None:
    """The figures after lifting with the samples' joint readings (None when no sample has them): pooled,
    across recordings (median, 95 % bootstrap interval), and how many images each mode produced."""
    lifted, modes = lifted_scores(acc.scores, acc.predictions, [it.sample for it in data.items], contexts, robots)
    if not lifted:
        return None
    per_recording = [{"recording": g["group"], "images": g["images"], "model": g["model"], "baseline": {}}
                     for g in grouped(lifted, [], lambda s: s.recording)]
    return {"modes": modes, **figures_of(summarise(lifted, robots)), "per_recording": per_recording,
            "across_recordings": across_recordings(per_recording)}


def _figures_with_recordings(scores: list, robots: list[str]) -> dict:
    per_recording = [{"recording": g["group"], "images": g["images"], "model": g["model"], "baseline": {}}
                     for g in grouped(scores, [], lambda s: s.recording)]
    return {**figures_of(summarise(scores, robots)), "per_recording": per_recording,
            "across_recordings": across_recordings(per_recording)}


def pipeline_figures(model, data: LoadedData, contexts, refine: bool = True, progress=None,
                     silhouette: bool = True, silhouette_scale: float = 0.5) -> dict:
    """The keypoint arch's whole pipeline (pipeline.py) on every image at its full resolution: the network
    after its stages (``network``), the kinematic fit without readings (``kinematic_fit``) and, where the
    sample has joint readings, FK(q) placed on the network's 3D keypoints (``with_joint_readings``, the
    default of predict --joints) and by RANSAC PnP of its 2D keypoints (``with_joint_readings_pnp``), the
    robot then known (readings come from one: its size sets the depths, ``pipeline.as_robot``), and one
    ``T_camera_base`` per recording fitted to all its frames (``with_joint_readings_recording``,
    recording_pose.py: the camera is fixed; with each recording's pose error against the truth); each pooled
    and across recordings, with the modes that produced them and the time per image. Mask and type scores are the
    pipeline's (``NetworkKeypoints.mask_prob`` against the label at the image's full resolution, and its type:
    both stages), not the main figures' (stage 1 at the input size)."""
    from dataclasses import replace as dc_replace

    from ..inference.lifting import points_from_depths
    from ..inference.masks import model_mask_threshold, robot_mask
    from ..inference.pipeline import as_robot, lift, network_keypoints
    from ..inference.silhouette import model_gate
    from .metrics import mask_iou_accuracy, score_image

    robots = model.config.robots
    threshold = model_mask_threshold(model)
    out: dict[str, list] = {"network": [], "kinematic_fit": [], "fixed_camera": [], "with_joint_readings": [],
                            "with_joint_readings_pnp": [], "with_joint_readings_recording": [],
                            "with_joint_readings_silhouette": []}
    recording_frames: dict[str, list] = {}
    image_only_frames: dict[str, list] = {}     # per recording: (index, network keypoints, kinematic fit, seconds)
    modes: dict[str, dict[str, int]] = {k: {} for k in out}
    times = {f"{k}_ms": [] for k in out}
    empty = np.zeros((1, 1), bool)
    seg: dict[int, dict] = {}
    n = len(data.items)
    for i, it in enumerate(data.items):
        s = it.sample
        cam, context = contexts[i].camera, contexts[i]
        rgb = it.dataset.load_rgb(s)
        t0 = time.perf_counter()
        net = network_keypoints(model, rgb, cam, refine)
        t1 = time.perf_counter()
        # the pipeline's own mask (crop stage inside its box) and type, against the full-resolution label
        true_mask = it.dataset.load_mask(s)
        iou, accuracy = mask_iou_accuracy(robot_mask(net.mask_prob, threshold), true_mask)
        seg[i] = {"mask_iou": iou, "mask_accuracy": accuracy, "empty_mask_accuracy": float(np.mean(~true_mask)),
                  "type_correct": net.robot == s.robot}
        variants = [("network", lift(net, cam, None, fit=False), t1 - t0)]
        t2 = time.perf_counter()
        variants.append(("kinematic_fit", lift(net, cam, None, fit=True), t1 - t0 + time.perf_counter() - t2))
        image_only_frames.setdefault(data.recordings[i], []).append((i, net, variants[-1][1], variants[-1][2]))
        dof = len(s.joints_camera_m)
        # joint readings come from a known robot: its size and kinematics, not the predicted type's
        known = as_robot(net, s.robot, model.config) if s.robot in robots else net
        if s.q and len(s.q) == dof and known.dof == dof:
            for key, how in (("with_joint_readings", "rigid"), ("with_joint_readings_pnp", "pnp")):
                t3 = time.perf_counter()
                variants.append((key, lift(known, cam, np.asarray(s.q, float), readings=how),
                                 t1 - t0 + time.perf_counter() - t3))
            if known.robot == s.robot:
                recording_frames.setdefault(data.recordings[i], []).append(
                    (i, FrameKeypoints(i, np.asarray(s.q, float), *known.keypoints()), t1 - t0,
                     robot_mask(known.mask_prob, threshold)))
        for key, est, seconds in variants:
            joints = est.joints_camera_m[:dof]
            if len(joints) < dof:      # a robot with fewer joints predicted: the network's own for the rest
                extra = points_from_depths(cam, net.used.keypoints_px[1 + len(joints):1 + dof],
                                           net.used.depths_m[1 + len(joints):1 + dof])
                joints = np.vstack([joints, extra])
            scored = score_image(joints, est.base_camera_m, empty, est.robot, np.asarray(s.joints_camera_m),
                                 np.asarray(s.base_camera_m), empty, s.robot, context, i)
            out[key].append(dc_replace(scored, **seg[i]))
            modes[key][est.mode] = modes[key].get(est.mode, 0) + 1
            times[f"{key}_ms"].append(seconds * 1000.0)
        if progress:
            progress(i + 1, n)
    recording_poses: dict[str, list] = {"with_joint_readings_recording": [], "with_joint_readings_silhouette": []}
    for name, frames in recording_frames.items():
        for key, variant in _recording_pose_scores(frames, data, contexts, seg, model_gate(model),
                                                   silhouette, silhouette_scale).items():
            scored, modes_of, seconds, summary = variant
            recording_poses[key].append({"recording": name, **summary})
            out[key] += scored
            for mode, count in modes_of.items():
                modes[key][mode] = modes[key].get(mode, 0) + count
            times[f"{key}_ms"] += seconds
    fixed_poses = []
    for name, frames in image_only_frames.items():
        scored, modes_of, seconds, summary = _fixed_camera_scores(model, frames, data, contexts, seg)
        fixed_poses.append({"recording": name, **summary})
        out["fixed_camera"] += scored
        for mode, count in modes_of.items():
            modes["fixed_camera"][mode] = modes["fixed_camera"].get(mode, 0) + count
        times["fixed_camera_ms"] += seconds
    note = "network keypoints after the crop stage" if refine else "network keypoints of the whole image"
    result = {"refine": refine, "silhouette": silhouette, "silhouette_scale": silhouette_scale, "stages_note": note}
    for key, scores in out.items():
        if scores:
            result[key] = {"modes": modes[key], "ms_per_image_median": float(np.median(times[f"{key}_ms"])),
                           **_figures_with_recordings(scores, robots)}
        else:
            result[key] = None
    for key, poses in recording_poses.items():
        if result.get(key) is not None:
            result[key]["recording_poses"] = poses
            result[key]["recording_pose_errors"] = _pose_error_summary(poses)
    if result.get("fixed_camera") is not None:
        result["fixed_camera"]["recording_poses"] = fixed_poses
        result["fixed_camera"]["recording_pose_errors"] = _fixed_pose_summary(fixed_poses)
    return result


MODE_FIXED_CAMERA = "fixed camera (shared base)"


def _fixed_camera_scores(model, frames: list, data: LoadedData, contexts, seg: dict) -> tuple:
    """One recording lifted image-only as one fixed camera (fixed_camera.py): the frames' type together,
    one ``T_camera_base`` for all of them, each frame's q with it held fixed; a frame the shared pose gives no
    q keeps its own kinematic fit. Returns (scores, modes, per-frame ms, summary: the shared base's error
    against the truth, the type and whether it is right)."""
    from dataclasses import replace as dc_replace

    from ..inference.lifting import points_from_depths
    from ..inference.pipeline import lift_fixed_camera
    from .metrics import score_image

    t = time.perf_counter()
    cam = contexts[frames[0][0]].camera
    fixed = lift_fixed_camera([net for _, net, _, _ in frames], [est for _, _, est, _ in frames], cam, model.config)
    robot, kin, pose, lifted = fixed.robot, fixed.model, fixed.pose, fixed.estimates
    frames_net = {i: net for (i, *_), net in zip(frames, fixed.nets)}
    index_of = {i: k for k, (i, *_) in enumerate(frames)}
    fit_ms = (time.perf_counter() - t) * 1000.0 / len(frames)
    empty = np.zeros((1, 1), bool)
    scores, modes = [], {}
    for (i, _, _, net_s), est in zip(frames, lifted):
        s = data.items[i].sample
        if pose is not None and pose.ok and index_of[i] in pose.q:
            points, mode = pose.joints_camera_m(kin, index_of[i]), MODE_FIXED_CAMERA
        else:
            points, mode = np.vstack([est.base_camera_m[None], est.joints_camera_m]), est.mode
        dof = len(s.joints_camera_m)
        joints = points[1:1 + dof]
        if len(joints) < dof:      # a robot with fewer joints: the network's own keypoints for the rest
            used = frames_net[i].used
            joints = np.vstack([joints, points_from_depths(cam, used.keypoints_px[len(points):1 + dof],
                                                           used.depths_m[len(points):1 + dof])])
        scored = score_image(joints, points[0], empty, robot, np.asarray(s.joints_camera_m),
                             np.asarray(s.base_camera_m), empty, s.robot, contexts[i], i)
        scores.append(dc_replace(scored, **{**seg[i], "type_correct": robot == s.robot}))
        modes[mode] = modes.get(mode, 0) + 1
    first = data.items[frames[0][0]].sample
    summary = {"ok": bool(pose is not None and pose.ok), "frames": len(frames), "robot": robot,
               "true_robot": first.robot, "type_correct": robot == first.robot}
    if pose is not None and pose.ok:
        summary.update(base_error_cm=100.0 * float(np.linalg.norm(pose.T_camera_base[:3, 3]
                                                                  - np.asarray(first.base_camera_m))),
                       support=pose.support, shared_frames=len(pose.shared_frames),
                       outlier_frames=len(pose.outlier_frames))
    else:
        summary["reason"] = pose.reason if pose is not None else f"'{robot}' is not a registry robot"
    return scores, modes, [net_s * 1000.0 + fit_ms for *_, net_s in frames], summary


def _fixed_pose_summary(poses: list[dict]) -> dict:
    """Over recordings: the shared base's error (median, p75, max), the recordings whose type is right."""
    ok = [p for p in poses if p["ok"]]
    out = {"recordings": len(poses), "failed": len(poses) - len(ok),
           "type_correct": sum(bool(p["type_correct"]) for p in poses)}
    if ok:
        v = np.array([p["base_error_cm"] for p in ok])
        out["base_error_cm"] = {"median": float(np.median(v)), "p75": float(np.percentile(v, 75)),
                                "max": float(v.max())}
    return out


MODE_RECORDING = "recording pose (hybrid)"


def _recording_pose_scores(frames: list, data: LoadedData, contexts, seg: dict, min_iou: float,
                           silhouette: bool = True, scale: float = 0.5) -> dict:
    """One recording's frames scored with the recording's ``T_camera_base`` applied to FK at each frame's
    readings: fitted to the keypoints (``with_joint_readings_recording``: recording_pose.py, hybrid) and then
    aligned to the network's masks (``with_joint_readings_silhouette``: silhouette.py, gate ``min_iou``); a
    recording whose fit fails keeps the network's 3D keypoints. Per variant: (scores, modes, per-frame ms,
    summary: the pose's error against the truth, spread, verdict); without ``silhouette`` only the first."""
    from dataclasses import replace as dc_replace

    from armsight.labeler.transforms import pose_error, transform_points

    from ..inference.lifting import keypoints_base_m, points_from_depths
    from ..inference.pipeline import robot_model
    from ..inference.recording_pose import camera_base_from_recording
    from ..inference.silhouette import refine_by_silhouette
    from .metrics import score_image

    first = data.items[frames[0][0]].sample
    kin, cam = robot_model(first.robot), contexts[frames[0][0]].camera
    t = time.perf_counter()
    pose = camera_base_from_recording(kin, [f for _, f, _, _ in frames], cam)
    fit_ms = (time.perf_counter() - t) * 1000.0 / len(frames)
    truth = true_T_camera_base(kin, np.asarray(first.q, float), first.base_camera_m, first.joints_camera_m)
    variants = {"with_joint_readings_recording": (pose.T_camera_base if pose.ok else None, fit_ms, {})}
    if silhouette and pose.ok:
        t = time.perf_counter()
        sil = refine_by_silhouette(kin, [f.q for _, f, _, _ in frames], [m for _, _, _, m in frames], cam,
                                   pose.T_camera_base, min_iou=min_iou, starts=pose.alternatives, scale=scale)
        t_found, r_found = pose_error(sil.T_found, truth)
        extra = {"silhouette_kept": sil.kept, "iou_before": sil.iou_before, "iou_after": sil.iou_after,
                 "iou_found": sil.iou_found, "evaluations": sil.evaluations,
                 "start": sil.start,
                 # the optimum whether kept or not: what the refinement would give without its IoU gate
                 "found_translation_error_cm": 100.0 * t_found, "found_rotation_error_deg": float(np.degrees(r_found))}
        variants["with_joint_readings_silhouette"] = (
            sil.T_camera_base, fit_ms + (time.perf_counter() - t) * 1000.0 / len(frames), extra)
    elif silhouette:
        variants["with_joint_readings_silhouette"] = (None, fit_ms, {})
    empty = np.zeros((1, 1), bool)
    out = {}
    for key, (T, ms, extra) in variants.items():
        scores, modes = [], {}
        for i, f, _, _ in frames:
            s = data.items[i].sample
            if T is not None:
                points = transform_points(T, keypoints_base_m(kin, f.q))
                mode = "silhouette" if key.endswith("silhouette") else MODE_RECORDING
            else:
                points, mode = points_from_depths(cam, f.keypoints_px, f.depths_m), "network (recording pose failed)"
            scored = score_image(points[1:], points[0], empty, s.robot, np.asarray(s.joints_camera_m),
                                 np.asarray(s.base_camera_m), empty, s.robot, contexts[i], i)
            scores.append(dc_replace(scored, **seg[i]))
            modes[mode] = modes.get(mode, 0) + 1
        summary = {"ok": T is not None, "frames": len(frames), "reason": pose.reason, **extra}
        if T is not None:
            t_m, r_rad = pose_error(T, truth)
            summary.update(translation_error_cm=100.0 * t_m, rotation_error_deg=float(np.degrees(r_rad)),
                           std_translation_mm=pose.std_translation_mm, std_rotation_deg=pose.std_rotation_deg,
                           reprojection_median_px=pose.reprojection_median_px, verdict=pose.verdict)
        out[key] = (scores, modes, [net_s * 1000.0 + ms for _, _, net_s, _ in frames], summary)
    return out


def _pose_error_summary(poses: list[dict]) -> dict:
    """Median (and 75th percentile) over recordings of the recording pose's errors; how many failed."""
    ok = [p for p in poses if p["ok"]]
    out = {"recordings": len(poses), "failed": len(poses) - len(ok)}
    if any("silhouette_kept" in p for p in ok):
        out["silhouette_kept"] = sum(bool(p.get("silhouette_kept")) for p in ok)
        found = np.array([p["found_translation_error_cm"] for p in ok])
        out["found_translation_error_cm"] = {"median": float(np.median(found)), "p75": float(np.percentile(found, 75)),
                                             "max": float(found.max())}
    for key in ("translation_error_cm", "rotation_error_deg"):
        if ok:
            v = np.array([p[key] for p in ok])
            out[key] = {"median": float(np.median(v)), "p75": float(np.percentile(v, 75)), "max": float(v.max())}
    if ok:
        out["std_translation_mm_median"] = float(np.median([np.linalg.norm(p["std_translation_mm"]) for p in ok
                                                            if p["std_translation_mm"]] or [np.nan]))
    return out


def recording_figures(acc, baseline: Baseline) -> dict:
    """metrics.json's baseline, per_recording, across_recordings, by_camera_model and by_distance_bin."""
    model, base = acc.scores, acc.baseline_scores
    per_recording = [{"recording": g["group"], "camera_model": next(s.camera_model for s in model
                                                                    if s.recording == g["group"]),
                      "images": g["images"], "model": g["model"], "baseline": g["baseline"]}
                     for g in grouped(model, base, lambda s: s.recording)]
    by_camera = []
    for g in grouped(model, base, lambda s: s.camera_model):
        recs = [r for r in per_recording if r["camera_model"] == g["group"]]
        by_camera.append({"camera_model": g["group"], "recordings": len(recs), "images": g["images"],
                          "model": g["model"], "baseline": g["baseline"],
                          "across_recordings": across_recordings(recs)})
    by_distance = sorted(grouped(model, base, lambda s: s.distance_bin), key=lambda g: DISTANCE_BINS.index(g["group"]))
    base_summary = acc.baseline_summary()
    return {"baseline": {**baseline.describe(), **figures_of(base_summary),
                         "joint_error_per_joint": base_summary.get("joint_error_per_joint", {})},
            "per_recording": per_recording,
            "across_recordings": across_recordings(per_recording),
            "by_camera_model": by_camera,
            "by_distance_bin": [{"distance_bin": g["group"], "images": g["images"], "model": g["model"],
                                 "baseline": g["baseline"]} for g in by_distance]}


@torch.no_grad()
def _write_overlays(model: MultiObjectiveNet, dataset: ArmDataset, indices: list[int], device, folder: Path) -> None:
    model.eval()
    for i in indices:
        item = dataset.items[i]
        row = dataset[i]
        targets = {k: v[None].to(device) for k, v in row.items() if k in ("K_input", "distortion")}
        mask_logits, joints, base, type_logits = model_outputs(model, (row["image"][None].to(device),), targets)
        robot = model.config.robots[int(type_logits.argmax())]
        dof = model.config.dof(item.sample.robot)
        camera = CameraIntrinsics.from_json(item.camera())
        image = item.dataset.load_rgb(item.sample)
        over = draw_overlay(image, camera, torch.sigmoid(mask_logits[0]).cpu().numpy(),
                            joints[0, :dof].cpu().numpy(), base[0].cpu().numpy(),
                            np.asarray(item.sample.joints_camera_m), np.asarray(item.sample.base_camera_m),
                            caption=f"{item.sample.id}  predicted {robot}",
                            mask_true=item.dataset.load_mask(item.sample) > 0)
        write_png(folder / f"{i:05d}_{item.sample.id.replace('/', '_')}.png", over)
