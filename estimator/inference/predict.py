"""``armsight predict RUN_DIR IMAGE_OR_DIR --out DIR``: per image a JSON of the outputs and an overlay.

Per image ``NAME``: ``NAME.json`` (robot type and probabilities, joints and base in the camera frame (m),
their pixels with the camera used, mask fraction; the keypoint arch adds the mode that produced the 3D
figures, the joint angles (read or fitted), ``T_camera_base`` and the stages run), ``NAME_mask.png``
(8-bit, 255 robot, at the image's size) and ``NAME_overlay.png`` (mask tinted, predicted joints red
circles, base magenta). Joints are the predicted robot's own (its joint count).

The keypoint arch back-projects with ``camera`` (``--camera``, default: the training dataset's), so any
calibrated camera works; an image of another size than the camera's is accepted when the aspect ratio is
the same (the camera is scaled, with a warning). With ``joints`` (a joints.csv, docs/formats.md), an image's
frame number is the last number in its file name, and the robot's kinematics at that row's readings is
placed on the keypoints (pipeline.lift: a rigid fit, or RANSAC PnP; or, ``readings="recording"``, one
``T_camera_base`` fitted to all the images with readings, for images of one fixed camera:
recording_pose.py); images without a row are predicted from the image alone.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import torch

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.dataset import atomic_folder, write_image
from armsight.labeler.errors import InputError

from ..data.datasets import WarnOnce, image_tensor, warn_sizes
from ..networks.checkpoint import load_run
from ..networks.device import resolve_device
from .masks import model_mask_threshold, robot_mask
from .overlays import draw_overlay, project_to_image, write_png

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp")


def list_images(inputs: list[Path]) -> list[Path]:
    """Image files of the arguments: files as given, folders' images (not recursive) in name order."""
    images: list[Path] = []
    for p in map(Path, inputs):
        if p.is_dir():
            found = sorted(q for q in p.iterdir() if q.suffix.lower() in IMAGE_SUFFIXES and q.is_file())
            if not found:
                raise InputError(f"no images ({', '.join(IMAGE_SUFFIXES)}) in the folder", path=p)
            images += found
        elif p.is_file():
            images.append(p)
        else:
            raise InputError("no such image or folder", path=p)
    names = [q.stem for q in images]
    if len(set(names)) != len(names):
        raise InputError("two images share a name; outputs would collide")
    return images


def read_image_rgb(path: Path) -> np.ndarray:
    image = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if image is None:
        raise InputError("cannot read image", path=path)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def _px(uv) -> list | None:
    return [float(uv[0]), float(uv[1])] if np.all(np.isfinite(uv)) else None


def frame_number(path: Path) -> int | None:
    """The frame number of an image: the last run of digits in its file name (``000123.png`` -> 123)."""
    found = re.findall(r"\d+", Path(path).stem)
    return int(found[-1]) if found else None


def camera_for_image(camera: CameraIntrinsics, size: tuple[int, int], warn_once, path: Path | None = None
                     ) -> CameraIntrinsics:
    """``camera`` for an image of ``size`` (w, h): itself, or scaled when only the resolution differs;
    InputError when the aspect ratio differs (the intrinsics cannot describe that image)."""
    w, h = size
    if (w, h) == (camera.width, camera.height):
        return camera
    if abs(w / h - camera.width / camera.height) > 0.01:
        raise InputError(f"the image is {w}x{h}, the camera {camera.width}x{camera.height} (another aspect "
                         "ratio): pass $camera with this image's intrinsics", path=path)
    warn_once(f"scaled{w}x{h}", f"images are {w}x{h}, the camera is {camera.width}x{camera.height}: using the "
                                "camera scaled to the image")
    return camera.scaled(w / camera.width)


@torch.no_grad()
def predict_images(run: str | Path, inputs: list[Path], out: str | Path, camera: CameraIntrinsics | None = None,
                   overwrite: bool = False, device: str = "auto", warn=None, progress=None,
                   joints: str | Path | None = None, refine: bool = True, fit: bool = True,
                   readings: str = "rigid", robot: str | None = None,
                   full_resolution: bool = False, fixed_camera: bool = False) -> list[dict]:
    """Run the model on every image; writes ``out`` atomically and returns the per-image records.
    ``joints``: a joints.csv of readings; ``refine``: the crop stage; ``fit``: the kinematic fit where an
    image has no readings; ``readings``: how readings place the robot, "rigid" or "pnp" per image
    (pipeline.lift) or "recording" (one pose for all images: a fixed camera);
    ``robot``: the robot known to be in the images (its size sets the depths, its kinematics the lifting;
    default: the predicted type) (keypoint arch); ``full_resolution``: with "recording", render the silhouette
    step at the camera's resolution instead of half of it (about twice the time); ``fixed_camera``: the
    images are of one fixed camera: without ``joints`` one type and one ``T_camera_base`` fitted to all of
    them (fixed_camera.py), with ``joints`` what ``readings="recording"`` does."""
    warn_once = WarnOnce(warn)
    out = Path(out)
    if full_resolution and readings != READINGS_RECORDING:
        raise InputError("$full_resolution renders the silhouette step of $readings recording; give that too")
    if out.exists() and not overwrite:
        raise InputError("output folder already exists (use $overwrite to replace it)", path=out)
    dev = resolve_device(device)
    model, meta = load_run(run, dev)
    images = list_images(inputs)
    camera = camera or CameraIntrinsics.from_json(meta["camera"])
    if getattr(model, "arch", "m18") == "keypoint":
        if robot is not None and robot not in model.config.robots:
            raise InputError(f"robot '{robot}' is not one of the model's robots {model.config.robots}", path=run)
        from .silhouette import render_scale

        return _predict_keypoint(model, meta, images, out, camera, overwrite, warn_once, progress, joints, refine,
                                 fit, readings, robot, render_scale(full_resolution), fixed_camera)
    for given, flag in ((joints, "$joints"), (robot, "$robot"), (fixed_camera or None, "$fixed_camera")):
        if given is not None:
            raise InputError(f"{flag} needs a keypoint-arch run (this run is the paper's m18 network)", path=run)
    cfg = model.config
    size = (cfg.input_width, cfg.input_height)
    records = []
    with atomic_folder(out, overwrite=overwrite) as tmp:
        for k, path in enumerate(images):
            rgb = read_image_rgb(path)
            h, w = rgb.shape[:2]
            warn_sizes(meta, {(w, h)}, warn_once)
            if (w, h) != (camera.width, camera.height):
                warn_once("camera", f"images are {w}x{h}, the camera is {camera.width}x{camera.height}: "
                                    "projections are scaled to the image")
            mask_logits, joints, base, type_logits = model(image_tensor(rgb, size)[None].to(dev))
            probs = torch.softmax(type_logits[0], 0).cpu().numpy()
            robot = cfg.robots[int(probs.argmax())]
            joints_m = joints[0, :cfg.dof(robot)].cpu().numpy()
            base_m = base[0].cpu().numpy()
            mask_prob = torch.sigmoid(mask_logits[0]).cpu().numpy()
            mask_full = cv2.resize(mask_prob, (w, h), interpolation=cv2.INTER_LINEAR) >= 0.5
            name = path.stem
            write_image(tmp / f"{name}_mask.png", mask_full.astype(np.uint8) * 255)
            write_png(tmp / f"{name}_overlay.png",
                      draw_overlay(rgb, camera, mask_prob, joints_m, base_m, caption=f"{robot} ({probs.max():.2f})"))
            record = {
                "image": str(path), "robot": robot,
                "type_probabilities": {r: float(p) for r, p in zip(cfg.robots, probs)},
                "joint_names": cfg.joint_names[robot],
                "joints_camera_m": joints_m.tolist(), "base_camera_m": base_m.tolist(),
                "joints_px": [_px(uv) for uv in project_to_image(camera, joints_m, (w, h))],
                "base_px": _px(project_to_image(camera, base_m, (w, h))[0]),
                "mask": f"{name}_mask.png", "mask_fraction": float(mask_full.mean()),
                "overlay": f"{name}_overlay.png", "image_size": [w, h], "input_size": list(size),
                "camera": camera.to_json(),
            }
            (tmp / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
            records.append(record)
            if progress:
                progress(k + 1, len(images))
    return records


MODE_RECORDING = "joint readings (recording pose)"
MODE_FIXED_CAMERA = "kinematic fit (fixed camera)"
READINGS_RECORDING = "recording"


def _place_by_fixed_camera(results: list[list], config) -> None:
    """``--fixed-camera`` without readings: the images are of one fixed camera, so they share one robot type
    and one ``T_camera_base`` (pipeline.lift_fixed_camera); each image's joints are fitted with it held
    fixed. Images of another size than the first are refused (InputError); where the shared fit fails the
    per-image fits stay, with a note."""
    from .pipeline import lift_fixed_camera

    if not results:
        return
    cam = results[0][2]
    for path, _, c, *_ in results:
        if (c.width, c.height) != (cam.width, cam.height):
            raise InputError(f"$fixed_camera fits one camera to all images: this one is {c.width}x{c.height}, "
                             f"the first {cam.width}x{cam.height} (predict each camera's images separately)",
                             path=path)
    fixed = lift_fixed_camera([r[4] for r in results], [r[5] for r in results], cam, config)
    for r, net, est in zip(results, fixed.nets, fixed.estimates):
        if est is not r[5]:
            r[6] = [*r[6], *est.notes]
        r[4], r[5] = net, est
    if fixed.pose is None or not fixed.pose.ok:
        reason = fixed.pose.reason if fixed.pose is not None else f"'{fixed.robot}' is not a registry robot"
        for r in results:
            r[6].append(f"fixed-camera fit failed ({reason}): per-image fit kept")
        return
    pose = fixed.pose
    for k, r in enumerate(results):
        est = r[5]
        if k not in pose.q:
            r[6].append("too few keypoints for the fixed-camera fit: per-image result kept")
            continue
        points = pose.joints_camera_m(fixed.model, k)
        est.robot, est.joints_camera_m, est.base_camera_m = fixed.robot, points[1:], points[0]
        est.mode, est.q, est.T_camera_base = MODE_FIXED_CAMERA, pose.q[k], pose.T_camera_base
        est.reprojection_rms_px = pose.reprojection_median_px[k]
        r[6].append(f"one T_camera_base and one type ({fixed.robot}) fitted to {len(results)} images "
                    f"({pose.support} agreeing, {len(pose.shared_frames) - len(pose.outlier_frames)} in the shared "
                    "fit); reprojection_rms_px is this image's median")


def _place_by_recording_pose(results: list[list], min_iou: float, gate_record: dict | None = None,
                             mask_threshold: float = 0.5, scale: float = 0.5) -> None:
    """``--readings recording``: one ``T_camera_base`` fitted to every image with readings (the images are of
    one fixed camera: recording_pose.py, hybrid, then aligned to the masks: silhouette.py, with the model's gate
    ``min_iou``; ``gate_record``, the checkpoint's ``silhouette_gate``, says how far off its validation
    recordings that overlapped no better were; the masks at the model's ``mask_threshold``, rendered at
    ``scale`` of the camera's resolution), then FK at each
    image's readings placed with it. Images of
    other sizes or robots than the first one with readings are refused (InputError); where the fit fails the
    per-image rigid fits stay, with a note."""
    from .pipeline import robot_model
    from .recording_pose import FrameKeypoints, camera_base_from_recording, with_silhouette
    from .silhouette import UNKNOWN_NOTE, validation_error_at, validation_note

    used = [r for r in results if r[3] is not None]
    if not used:
        return
    cam, robot = used[0][2], used[0][5].robot
    for path, _, c, _, _, est, _ in used:
        if (c.width, c.height) != (cam.width, cam.height) or est.robot != robot:
            raise InputError(f"$readings recording fits one camera to all images: this one is "
                             f"{c.width}x{c.height} showing a {est.robot}, the first {cam.width}x{cam.height} "
                             f"showing a {robot} (give $robot, or predict the recordings separately)", path=path)
    kin = robot_model(robot)
    frames = [FrameKeypoints(r[1] if r[1] is not None else i, np.asarray(r[3], float), *r[4].keypoints())
              for i, r in enumerate(used)]
    pose = with_silhouette(camera_base_from_recording(kin, frames, cam), kin, frames, cam,
                           [robot_mask(r[5].mask_prob, mask_threshold) for r in used], min_iou=min_iou,
                           scale=scale)
    if not pose.ok:
        for r in used:
            r[6].append(f"recording pose failed ({pose.reason}): per-image rigid fit kept")
        return
    trust = (validation_note(validation_error_at(gate_record, pose.silhouette["iou_after"])) or UNKNOWN_NOTE) \
        if pose.silhouette else None
    for r, f in zip(used, frames):
        est = r[5]
        points = pose.joints_camera_m(kin, f.q)
        est.joints_camera_m, est.base_camera_m = points[1:], points[0]
        est.mode, est.q, est.T_camera_base = MODE_RECORDING, f.q, pose.T_camera_base
        est.reprojection_rms_px = pose.per_frame_median_px.get(f.frame)
        sil = pose.silhouette or {}
        r[6].append(f"T_camera_base fitted to {len(used)} images (keypoint fit std "
                    f"{np.round(pose.std_translation_mm or [], 1)} mm, verdict {pose.verdict}; mask IoU "
                    f"{sil.get('iou_before', float('nan')):.3f} -> {sil.get('iou_after', float('nan')):.3f}); "
                    "reprojection_rms_px is this image's median")
        if trust:
            r[6].append(trust)


def _predict_keypoint(model, meta: dict, images: list[Path], out: Path, camera: CameraIntrinsics, overwrite: bool,
                      warn_once, progress, joints, refine: bool, fit: bool, readings_lift: str,
                      robot: str | None = None, silhouette_scale: float = 0.5,
                      fixed_camera: bool = False) -> list[dict]:
    from armsight.labeler.session import joints_csv_columns, read_joint_readings

    from .pipeline import MODE_PNP, MODE_READINGS, lift, network_keypoints

    cfg = model.config
    threshold = model_mask_threshold(model)
    readings: dict[int, np.ndarray] = {}
    if joints is not None:
        joints = Path(joints)
        if not joints.is_file():
            raise InputError("joints file not found", path=joints)
        n_q = joints_csv_columns(joints)
        readings = read_joint_readings(joints, n_q, f"a {n_q}-joint robot")
    if fixed_camera and joints is not None:
        readings_lift = READINGS_RECORDING      # readings and a fixed camera: one pose for all images
    recording = readings_lift == READINGS_RECORDING
    if recording and joints is None:
        raise InputError("$readings recording needs $joints (joint readings of the images)")
    if fixed_camera and not fit:
        raise InputError("$fixed_camera fits the images' joints; it cannot go with $no_fit")
    results = []
    for k, path in enumerate(images):
        rgb = read_image_rgb(path)
        h, w = rgb.shape[:2]
        cam = camera_for_image(camera, (w, h), warn_once, path)
        frame = frame_number(path)
        q = readings.get(frame) if frame is not None else None
        notes = []
        if joints is not None and q is None:
            notes.append(f"no joint readings for frame {frame} in {joints.name}: image only")
        net = network_keypoints(model, rgb, cam, refine, robot)
        est = lift(net, cam, q, fit, "rigid" if recording else readings_lift)
        if q is not None and est.mode not in (MODE_PNP, MODE_READINGS):
            q = None                     # the readings were not used (see the notes)
        results.append([path, frame, cam, q, net, est, notes + est.notes])
        if progress:
            progress(k + 1, len(images))
    if fixed_camera and not recording:
        _place_by_fixed_camera(results, cfg)
    if recording:
        from .silhouette import model_gate

        _place_by_recording_pose(results, model_gate(model), meta.get("silhouette_gate"), threshold,
                                 scale=silhouette_scale)
    records = []
    with atomic_folder(out, overwrite=overwrite) as tmp:
        for path, frame, cam, q, net, est, notes in results:
            rgb = read_image_rgb(path)
            h, w = rgb.shape[:2]
            name = path.stem
            mask_full = robot_mask(est.mask_prob, threshold)
            write_image(tmp / f"{name}_mask.png", mask_full.astype(np.uint8) * 255)
            prob = est.type_probabilities[est.robot]
            write_png(tmp / f"{name}_overlay.png",
                      draw_overlay(rgb, cam, est.mask_prob, est.joints_camera_m, est.base_camera_m,
                                   mask_threshold=threshold,
                                   caption=f"{est.robot} ({prob:.2f}) {est.mode}"))
            record = {
                "image": str(path), "frame": frame, "arch": "keypoint", "robot": est.robot,
                "type_probabilities": est.type_probabilities, "joint_names": cfg.joint_names[est.robot],
                "mode": est.mode, "joints_camera_m": est.joints_camera_m.tolist(),
                "base_camera_m": est.base_camera_m.tolist(),
                "q": None if est.q is None else np.asarray(est.q).tolist(),
                "q_source": None if est.q is None else ("joint readings" if q is not None else "kinematic fit"),
                "T_camera_base": None if est.T_camera_base is None else np.asarray(est.T_camera_base).tolist(),
                "reprojection_rms_px": est.reprojection_rms_px,
                "network": {"keypoints_px": [_px(uv) for uv in est.keypoints_px],
                            "joints_camera_m": est.network_joints_camera_m.tolist(),
                            "base_camera_m": est.network_base_camera_m.tolist()},
                "joints_px": [_px(uv) for uv in project_to_image(cam, est.joints_camera_m, (w, h))],
                "base_px": _px(project_to_image(cam, est.base_camera_m, (w, h))[0]),
                "stages": est.stages, "crop_box_px": None if est.crop_box_px is None else list(est.crop_box_px),
                "mask": f"{name}_mask.png", "mask_fraction": float(mask_full.mean()),
                "overlay": f"{name}_overlay.png", "image_size": [w, h],
                "input_size": [cfg.input_width, cfg.input_height], "camera": cam.to_json(), "notes": notes,
            }
            (tmp / f"{name}.json").write_text(json.dumps(record, indent=2) + "\n")
            records.append(record)
    return records
