"""``armsight locate-camera``: markerless hand-eye calibration of a fixed camera from one recording.

The keypoint network runs on every frame of a session that has joint readings (both stages with
``refine``); its keypoints, depths and in-frame probabilities, put against FK at each frame's readings, give
one ``T_camera_base`` for the recording (``recording_pose.camera_base_from_recording``). The result is a
calibration.json (docs/formats.md, ``"method": "markerless"``) that ``armsight label`` reads.
"""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np

from armsight.labeler.dataset import atomic_file, atomic_folder
from armsight.labeler.errors import InputError
from armsight.labeler.robots import registry_names, robot_spec
from armsight.labeler.session import load_session, read_json, read_rgb

from ..networks.checkpoint import load_run
from ..networks.device import resolve_device
from .masks import model_mask_threshold, robot_mask
from .pipeline import network_keypoints, robot_model
from .recording_pose import FrameKeypoints, RecordingPose, camera_base_from_recording, with_silhouette
from .silhouette import model_gate, render_scale, validation_error_at

NETWORK_BGR = (0, 220, 255)      # overlays: the network's keypoints (yellow crosses)


def _session_frames(session, warn) -> tuple[list, list[dict]]:
    """(frames with readings and an image, [{"frame", "reason"}] of images without a joints.csv row). Any
    other bad frame (a bad row, a missing image) is an InputError naming its file and frame."""
    rgb_dir = session.path / "rgb"
    skipped = []
    for index, err in session.bad_frames.items():
        path = Path(err.path) if err.path is not None else None
        if path is not None and path.parent == rgb_dir and path.is_file():     # an image with no row
            skipped.append({"frame": index, "reason": "no row in joints.csv"})
        else:
            raise err
    if skipped and warn:
        warn(f"{len(skipped)} image(s) without a joints.csv row skipped: frames "
             f"{', '.join(str(s['frame']) for s in skipped)}")
    return session.frames, skipped


def _check_robot(name: str, model, where: Path) -> None:
    if name not in registry_names():
        raise InputError(f"robot '{name}' is not a registry robot {registry_names()}: locate-camera needs its "
                         "kinematics", path=where)
    if name not in model.config.robots:
        raise InputError(f"robot '{name}' is not one of the model's robots {list(model.config.robots)}", path=where)


def locate_camera(run, session: Path, method: str = "hybrid", refine: bool = True, robot: str | None = None,
                  device: str = "cpu", progress=None, warn=None, silhouette: bool = True,
                  full_resolution: bool = False) -> tuple[RecordingPose, list[dict]]:
    """``T_camera_base`` of the session's fixed camera from the keypoint model ``run`` (run folder or
    checkpoint) and the joint readings. ``robot``: a registry name overriding session.json's. Returns the
    pose and per-frame records (frame, image, q, the network's keypoints, reprojection median px; images
    without a joints.csv row as {"frame", "skipped"}); ``progress(done, total)``, ``warn(message)``;
    ``silhouette``: then align the rendered robot to the network's masks (recording_pose.with_silhouette), the
    pose's ``silhouette["validation"]`` saying how far off the model's validation recordings were that
    overlapped their masks no better (silhouette.validation_error_at; None for a checkpoint without a
    chosen gate); ``full_resolution``: render the silhouette step at the camera's resolution instead of half
    of it (about twice the time; the model's gate and validation rows were measured at half resolution)."""
    session = Path(session)
    meta_path = session / "session.json"
    data = load_session(session, robot_override=robot_spec(robot) if robot is not None else None, need_depth=False)
    frames, skipped = _session_frames(data, warn)
    if not frames:
        raise InputError("no frame has both an image and a joints.csv row", path=session)
    model, meta = load_run(run, resolve_device(device))
    if getattr(model, "arch", "m18") != "keypoint":
        raise InputError("locate-camera needs a keypoint-arch model (this run is the paper's m18 network)", path=run)
    name = data.robot.name
    _check_robot(name, model, Path(run) if robot is not None else meta_path)
    kin = robot_model(name)
    camera = data.camera
    threshold = model_mask_threshold(model)
    keypoints, records, masks = [], [], []
    for k, frame in enumerate(frames):
        rgb = read_rgb(frame.rgb, camera, frame.index)
        net = network_keypoints(model, rgb, camera, refine, robot=name)
        kp, depths, conf = net.keypoints()
        keypoints.append(FrameKeypoints(frame.index, np.asarray(frame.q, float), kp, depths, conf))
        masks.append(robot_mask(net.mask_prob, threshold))
        records.append({"frame": frame.index, "image": str(frame.rgb), "robot": name, "q": frame.q.tolist(),
                        "keypoints_px": kp.tolist(), "in_frame": conf.tolist(), "stages": net.stages,
                        "notes": net.notes})
        if progress:
            progress(k + 1, len(frames))
    pose = camera_base_from_recording(kin, keypoints, camera, method=method)
    if silhouette:
        pose = with_silhouette(pose, kin, keypoints, camera, masks, min_iou=model_gate(model),
                               scale=render_scale(full_resolution))
        if pose.silhouette is not None:     # how far off the validation recordings that overlapped no better were
            pose.silhouette["validation"] = validation_error_at(meta.get("silhouette_gate"),
                                                                pose.silhouette["iou_after"])
    pose.frames_rejected = sorted(skipped + pose.frames_rejected, key=lambda r: r["frame"])
    for r in records:
        r["reprojection_median_px"] = pose.per_frame_median_px.get(r["frame"])
    records += [{"frame": s["frame"], "skipped": s["reason"]} for s in skipped]
    return pose, sorted(records, key=lambda r: r["frame"])


def write_calibration(pose: RecordingPose, path: str | Path, overwrite: bool = True) -> None:
    """calibration.json of ``pose`` (to a temporary name, then renamed); InputError when the fit failed."""
    if not pose.ok:
        raise InputError(f"no calibration written: {pose.reason}", path=path)
    with atomic_file(path, overwrite=overwrite) as tmp:
        tmp.write_text(json.dumps(pose.to_calibration_json(), indent=2) + "\n")


def write_overlays(pose: RecordingPose, session: Path, records: list[dict], out: str | Path,
                   overwrite: bool = False) -> None:
    """Per used frame ``NNNNNN.png`` in folder ``out``: FK at the frame's readings placed by the fitted
    ``T_camera_base`` (red skeleton, magenta base) and the network's keypoints (yellow crosses)."""
    from armsight.labeler.camera import CameraIntrinsics

    from .overlays import draw_overlay, write_png

    if not pose.ok:
        raise InputError(f"no overlays written: {pose.reason}", path=out)
    meta_path = Path(session) / "session.json"
    try:
        camera = CameraIntrinsics.from_json(read_json(meta_path, "session.json").get("camera"))
    except ValueError as exc:
        raise InputError(str(exc), path=meta_path) from None
    with atomic_folder(out, overwrite=overwrite) as tmp:
        for r in records:
            if "skipped" in r:
                continue
            rgb = read_rgb(Path(r["image"]), camera, r["frame"])
            points = pose.joints_camera_m(robot_model(r["robot"]), np.asarray(r["q"]))
            err = r.get("reprojection_median_px")
            caption = f"frame {r['frame']}: median {err:.1f} px" if err is not None else f"frame {r['frame']}"
            image = draw_overlay(rgb, camera, None, points[1:], points[0], caption=caption)
            for uv, p in zip(np.asarray(r["keypoints_px"], float), r["in_frame"]):
                if np.all(np.isfinite(uv)) and np.all(np.abs(uv) < 1e5):
                    cv2.drawMarker(image, (int(round(uv[0])), int(round(uv[1]))), NETWORK_BGR,
                                   cv2.MARKER_TILTED_CROSS, 10, 2 if p >= 0.5 else 1, cv2.LINE_AA)
            write_png(tmp / f"{r['frame']:06d}.png", image)
