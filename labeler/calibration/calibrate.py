"""The calibrate job: capture folder -> detections -> closed-form starts -> refinement -> verdict -> Calibration.

A capture is a session (docs/formats.md) with a ``marker`` in session.json and no depth needed. The mount
(``CalibrateConfig.mount``, mount.py) says what moves: eye-to-hand, a fixed camera and the target on the flange
(solving ``T_camera_base``, ``T_flange_marker``); eye-in-hand, the camera on the flange and the target fixed
(``T_flange_camera``, ``T_base_target``). Both read joint readings (+ the robot model) or flange poses.
Frames are ordered by their joint values (not their file names) before anything order-sensitive, so the
result does not depend on the order the frames were recorded or named in.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from ..camera import CameraIntrinsics
from ..dataset import write_image
from ..errors import InputError
from ..kinematics import RobotModel
from ..session import Session, load_session, read_rgb
from .handeye import HandEye, closed_form_starts, pnp_pose
from .mount import EYE_IN_HAND, EYE_TO_HAND, MOUNTS, unknowns
from .quality import Targets, Verdict, judge
from .refine import FrameObservation, RefineError, RefineOptions, RefineResult, information_matrix, refine
from .result import Calibration
from .targets import Detection, MarkerDetector, MarkerSpec

INPUTS = ("auto", "joints", "poses")


@dataclass
class CalibrateConfig:
    """Options of ``armsight calibrate`` (written into calibration.json as ``calibrate_config``)."""

    refine_intrinsics: bool = False
    joint_noise_deg: float = 0.0
    target_translation_mm: float = 1.0
    target_rotation_deg: float = 0.1
    max_rms_px: float = 2.0
    min_frames: int = 3
    sigma_px: float = 0.5
    max_iterations: int = 100
    reject_outliers: bool = True
    inputs: str = "auto"             # joints (joints.csv + the robot model), poses (poses.csv), auto: joints if any
    pose_noise_deg: float = 0.0      # poses: treat the flange poses as measurements with these sigmas (rotation,
    pose_noise_mm: float = 0.0       # about each axis; translation, along each); 0: exact
    mount: str = EYE_TO_HAND         # eye_to_hand (fixed camera, target on the flange) or eye_in_hand

    def __post_init__(self):
        if self.inputs not in INPUTS:
            raise InputError(f"inputs must be one of {', '.join(INPUTS)}, got '{self.inputs}'")
        if self.mount not in MOUNTS:
            raise InputError(f"mount must be one of {', '.join(MOUNTS)}, got '{self.mount}'")
        if self.joint_noise_deg < 0 or self.pose_noise_deg < 0 or self.pose_noise_mm < 0:
            raise InputError("the joint and pose noise sigmas must be >= 0")
        if (self.pose_noise_deg > 0) != (self.pose_noise_mm > 0):
            raise InputError("a pose noise needs both sigmas, rotation (deg) and translation (mm)")

    def targets(self) -> Targets:
        return Targets(self.target_translation_mm, self.target_rotation_deg)


@dataclass
class CalibrationRun:
    """Everything one calibration produced (the Calibration record plus what overlays and tests need)."""

    calibration: Calibration
    refined: RefineResult
    verdict: Verdict
    spec: MarkerSpec
    camera: CameraIntrinsics
    observations: list[FrameObservation]
    detections: dict[int, Detection] = field(default_factory=dict)
    rejected: list[tuple[int, str]] = field(default_factory=list)
    session: Session | None = None
    model: RobotModel | None = None
    flange_poses: dict[int, np.ndarray] = field(default_factory=dict)   # poses input: frame -> T_base_flange
    images: dict[int, Path] = field(default_factory=dict)               # poses input: frame -> rgb image


def flange_jacobian(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """(6, dof) body-frame [rot, trans] derivative of ``T_base_flange`` w.r.t. the joints (gtsam's Pose3
    tangent order: ``T_base_flange(q + dq) ~ T_base_flange(q) @ Exp(J dq)``).

    Pinocchio's analytic frame Jacobian in the LOCAL frame (flange axes) with its [v; omega] rows swapped."""
    J = model.flange_jacobian(q)
    return np.vstack([J[3:], J[:3]])


def marker_spec_of(session: Session) -> MarkerSpec:
    if session.marker is None:
        raise InputError("session.json has no 'marker': a calibration capture needs the target's spec "
                         "(see calibration_data/markers/ or `armsight make-target`)",
                         path=session.path / "session.json")
    try:
        return MarkerSpec.from_json(session.marker)
    except ValueError as exc:
        raise InputError(str(exc), path=session.path / "session.json") from None


def detect_frames(session: Session, spec: MarkerSpec, model: RobotModel, progress=None
                  ) -> tuple[list[FrameObservation], list[tuple[int, str]], dict[int, Detection]]:
    """Detect the marker in every frame; observations for usable frames and (frame, reason) for the rest."""
    detector = MarkerDetector(spec)
    rejected = [(i, err.problem) for i, err in session.bad_frames.items()]
    obs, detections = [], {}
    for n, frame in enumerate(session.frames):
        try:
            image = read_rgb(frame.rgb, session.camera, frame.index)
        except InputError as exc:
            rejected.append((frame.index, exc.problem))
            continue
        det = detector.detect(image)
        detections[frame.index] = det
        if det.reason is not None:
            rejected.append((frame.index, det.reason))
        else:
            T_cm = pnp_pose(spec, det.ids, det.uv_px, session.camera)
            if T_cm is None:
                rejected.append((frame.index, "PnP failed on the detected corners"))
            else:
                T_bf = model.fk(frame.q).T_base_flange
                obs.append(FrameObservation(frame.index, T_bf, det.ids, det.uv_px, T_cm))
        if progress:
            progress(n + 1, len(session.frames))
    return obs, sorted(rejected), detections


def _too_few_message(n_used: int, rejected: list[tuple[int, str]], spec: MarkerSpec, min_frames: int) -> str:
    reasons: dict[str, int] = {}
    for _, why in rejected:
        key = why.split(" (saw")[0] if "not found" in why else why
        reasons[key] = reasons.get(key, 0) + 1
    summary = "; ".join(f"{k}: {v}" for k, v in sorted(reasons.items(), key=lambda kv: -kv[1])[:3])
    hint = (f"check session.json's marker ({spec.identity_keys}) against the printed target"
            if any("not detected" in r or "not found" in r for r in reasons) else
            "record more poses with the whole marker in view")
    return (f"only {n_used} usable frames, need at least {min_frames} ({spec.describe()}; {summary}); {hint}")


def calibrate_observations(obs: list[FrameObservation], spec: MarkerSpec, camera: CameraIntrinsics,
                           config: CalibrateConfig = CalibrateConfig(), model: RobotModel | None = None,
                           qs: dict[int, np.ndarray] | None = None, rejected: list[tuple[int, str]] | None = None,
                           pose_noise: bool = False, readings: str = "joints.csv") -> CalibrationRun:
    """Closed-form starts, refinement, verdict and the Calibration record from detected frames (their mount is
    ``config.mount``).

    ``model`` and ``qs`` (frame -> joint values) are needed only for ``joint_noise_deg``."""
    rejected = list(rejected or [])
    if len(obs) < max(config.min_frames, 3):
        raise InputError(_too_few_message(len(obs), rejected, spec, max(config.min_frames, 3)))
    # canonical order: by joint readings (flange pose), not by frame name
    obs = sorted((replace(o, mount=config.mount) for o in obs),
                 key=lambda o: tuple(np.round(o.T_base_flange[:3, :].ravel(), 9)))
    points = spec.object_points()
    starts, failed = closed_form_starts(np.array([o.T_chain for o in obs]),
                                        np.array([o.T_camera_marker for o in obs]))
    opts = RefineOptions(sigma_px=config.sigma_px, max_iterations=config.max_iterations,
                         reject_outliers=config.reject_outliers)
    if config.joint_noise_deg > 0:
        opts = _joint_noise_options(obs, spec, config, model, qs, opts)
    elif pose_noise:
        opts = _pose_noise(obs, config, opts)
    try:
        result = refine(obs, points, camera, starts, opts)
        if config.refine_intrinsics:
            _check_intrinsics_constrained(result, obs, points, camera)
            first = result
            result = refine([o for o in obs if o.frame in set(first.used)], points, camera,
                            {first.start: _as_start(first)}, replace(opts, refine_intrinsics=True))
            result.rejected = first.rejected + result.rejected
            result.start_costs = first.start_costs
    except RefineError as exc:
        raise InputError(f"{exc}; check that {readings} matches the images and the marker spec is right") from None
    if result.rms_px > config.max_rms_px:
        raise InputError(f"the calibration does not fit the data: reprojection RMS {result.rms_px:.2f} px after "
                         f"refinement (limit {config.max_rms_px:g} px); check the marker size in session.json "
                         f"({spec.describe()}) and that {readings} rows match the images")
    used = [o for o in obs if o.frame in set(result.used)]
    verdict = judge(result.covariance, result.X, result.Y, np.array([o.T_base_flange for o in used]), points,
                    result.camera, result.sigma_px, config.targets(), result.covariance_error, config.mount)
    rejected = sorted(rejected + result.rejected)
    target_key = "flange_marker" if config.mount == EYE_TO_HAND else "base_target"
    extra = {
        "reprojection_rms_px": round(result.rms_px, 4),
        "frames_used": len(result.used),
        "frames_rejected": [{"frame": f, "reason": r} for f, r in rejected],
        "std_translation_mm": [round(v, 4) for v in verdict.std_translation_mm],
        "std_rotation_deg": [round(v, 5) for v in verdict.std_rotation_deg],
        "verdict": verdict.verdict,
        "advice": verdict.advice,
        "more_poses": verdict.more_poses,
        "weakest_direction": verdict.weakest,
        f"std_{target_key}_translation_mm": [round(v, 4) for v in verdict.std_target_translation_mm],
        f"std_{target_key}_rotation_deg": [round(v, 5) for v in verdict.std_target_rotation_deg],
        "std_frames": STD_FRAMES[config.mount],
        "frame_rms_px": {str(f): round(v, 4) for f, v in sorted(result.frame_rms_px.items())},
        "corner_sigma_px": round(result.sigma_px, 4),
        "start_method": result.start,
        "start_costs": {k: float(f"{v:.6g}") for k, v in result.start_costs.items()},
        "closed_form_failed": failed,
        "covariance": None if result.covariance is None else result.covariance.tolist(),
        "covariance_tangent": COVARIANCE_TANGENTS[config.mount],
        "marker": spec.to_json(),
        "calibrate_config": asdict(config),
    }
    if config.refine_intrinsics:
        extra["camera"] = result.camera.to_json()
    if result.joint_errors_rad and pose_noise:       # d in sigmas: the flange pose error is J d
        J = {o.frame: o.flange_jacobian for o in obs}
        extra["flange_pose_errors"] = {
            str(f): {"rotation_deg": np.degrees(J[f] @ v)[:3].round(4).tolist(),
                     "translation_mm": (1000.0 * (J[f] @ v)[3:]).round(4).tolist()}
            for f, v in sorted(result.joint_errors_rad.items())}
    elif result.joint_errors_rad:
        extra["joint_errors_deg"] = {str(f): np.degrees(v).round(4).tolist()
                                     for f, v in sorted(result.joint_errors_rad.items())}
    calib = calibration_record(config.mount, result.X, result.Y, extra)
    return CalibrationRun(calib, result, verdict, spec, result.camera, obs, {}, rejected)


STD_FRAMES = {
    EYE_TO_HAND: "T_camera_base: camera axes (base origin in the camera frame); T_flange_marker: flange axes",
    EYE_IN_HAND: "T_flange_camera: flange axes (camera origin in the flange frame); T_base_target: base axes",
}
COVARIANCE_TANGENTS = {
    EYE_TO_HAND: "[rot, trans] body frame of T_camera_base (base axes) then T_flange_marker (marker axes), "
                 "T' = T @ Exp(xi)",
    EYE_IN_HAND: "[rot, trans] body frame of T_camera_flange = inv(T_flange_camera) (flange axes) then "
                 "T_base_target (target axes), T' = T @ Exp(xi)",
}


def calibration_record(mount: str, X: np.ndarray, Y: np.ndarray, extra: dict) -> Calibration:
    """The Calibration of a solved X, Y (mount.py): the mount's named transforms."""
    named = unknowns(mount, X, Y)
    if mount == EYE_TO_HAND:
        return Calibration(named["T_camera_base"], named["T_flange_marker"], extra)
    return Calibration(None, None, extra, mount, named["T_flange_camera"], named["T_base_target"])


def _as_start(result: RefineResult) -> HandEye:
    return HandEye(result.X, result.Y)


def _check_intrinsics_constrained(result: RefineResult, obs, points, camera: CameraIntrinsics) -> None:
    """Refuse --refine-intrinsics unless the poses pin fx, fy, cx, cy down (std < 1 % of f / of the size)."""
    used = [o for o in obs if o.frame in set(result.used)]
    need = 8
    if len(used) < need:
        raise InputError(f"$refine_intrinsics needs at least {need} usable poses with the marker at varied "
                         f"distances and tilts, got {len(used)}; record more or calibrate the intrinsics "
                         "separately (OpenCV calibrateCamera)")
    info = information_matrix(result.X, result.Y, [o.T_chain for o in used],
                              [points[o.ids] for o in used], camera, max(result.sigma_px, 0.1), intrinsics=True)
    try:
        cov = np.linalg.inv(info)
        std = np.sqrt(np.clip(np.diag(cov)[12:], 0, None))
    except np.linalg.LinAlgError:
        std = np.full(4, np.inf)
    # what a dedicated intrinsic calibration reaches: a fraction of a percent
    limits = np.array([0.0025 * camera.fx, 0.0025 * camera.fy, 0.005 * camera.width, 0.005 * camera.height])
    if not np.all(std <= limits):
        raise InputError(f"$refine_intrinsics: these {len(used)} poses cannot constrain the intrinsics "
                         f"(predicted std fx {std[0]:.1f} px, fy {std[1]:.1f} px, cx {std[2]:.1f} px, "
                         f"cy {std[3]:.1f} px; need < 0.25 % of f, 0.5 % of the image size); "
                         "add poses nearer and farther and tilted more, "
                         "or calibrate the intrinsics separately")


def _joint_noise_options(obs, spec: MarkerSpec, config: CalibrateConfig, model, qs, opts: RefineOptions):
    if model is None or qs is None:
        raise InputError("$joint_noise_deg needs the robot model and joint readings")
    if not 0 < config.joint_noise_deg <= 5:
        raise InputError(f"$joint_noise_deg must be in (0, 5] deg, got {config.joint_noise_deg:g}")
    min_corners = min(len(o.ids) for o in obs)
    if 2 * min_corners <= model.dof or len(obs) < 6:
        raise InputError(f"$joint_noise_deg: the data cannot separate joint errors from the calibration "
                         f"({len(obs)} poses, {min_corners} corners in the sparsest frame = {2 * min_corners} "
                         f"measurements for {model.dof} joint errors); use a ChArUco board and at least 6 poses")
    for o in obs:
        o.flange_jacobian = flange_jacobian(model, qs[o.frame])
    return replace(opts, joint_noise_rad=float(np.radians(config.joint_noise_deg)))


def capture_inputs(capture: Path, asked: str = "auto") -> str:
    """Which readings calibrate uses: "joints" (joints.csv and the robot model) or "poses" (poses.csv);
    ``auto``: joints where the capture has a joints.csv, else poses."""
    from ..flange_poses import POSES_CSV

    if asked == "auto":
        asked = "joints" if (capture / "joints.csv").is_file() or not (capture / POSES_CSV).is_file() else "poses"
    return asked


def capture_mount(capture: Path, asked: str | None = None) -> str:
    """The capture's mount: ``asked``, else session.json's optional ``mount``, else eye-to-hand; InputError
    naming session.json where it states another mount than ``asked``."""
    from ..session import read_json

    path = Path(capture) / "session.json"
    if not path.is_file():          # reported where the capture is read
        return asked or EYE_TO_HAND
    stated = read_json(path, "session.json").get("mount")
    if stated is not None and stated not in MOUNTS:
        raise InputError(f"'mount' must be one of {', '.join(MOUNTS)}, got {stated!r}", path=path)
    if asked is None:
        return stated or EYE_TO_HAND
    if stated is not None and stated != asked:
        raise InputError(f"the capture is {stated.replace('_', '-')} ('mount'), the calibration was asked for "
                         f"{asked.replace('_', '-')}", path=path)
    return asked


def _pose_noise(obs: list[FrameObservation], config: CalibrateConfig, opts: RefineOptions) -> RefineOptions:
    """Flange poses as measurements: each frame's pose error is ``diag(sigmas) @ d``, d ~ N(0, I), in the
    flange's body tangent [rot, trans] (the joint-noise machinery with a scaled identity as its Jacobian)."""
    if not 0 < config.pose_noise_deg <= 5 or not 0 < config.pose_noise_mm <= 50:
        raise InputError(f"the pose noise must be within (0, 5] deg and (0, 50] mm, got {config.pose_noise_deg:g} "
                         f"deg and {config.pose_noise_mm:g} mm")
    min_corners = min(len(o.ids) for o in obs)
    if 2 * min_corners <= 6 or len(obs) < 6:
        raise InputError(f"a pose noise: the data cannot separate pose errors from the calibration ({len(obs)} "
                         f"poses, {min_corners} corners in the sparsest frame); use a ChArUco board and at least "
                         "6 poses")
    J = np.diag([np.radians(config.pose_noise_deg)] * 3 + [config.pose_noise_mm / 1000.0] * 3)
    for o in obs:
        o.flange_jacobian = J
    return replace(opts, joint_noise_rad=1.0)


def calibrate_pose_capture(capture: str | Path, config: CalibrateConfig = CalibrateConfig(), progress=None
                           ) -> CalibrationRun:
    """Calibrate from a capture with flange poses (poses.csv) instead of joint readings: no robot model is
    needed (session.json's robot is not read). InputError (one line) on bad input."""
    from ..flange_poses import POSES_CSV, read_flange_poses
    from ..session import read_json

    capture = Path(capture)
    meta_path = capture / "session.json"
    meta = read_json(meta_path, "session.json")
    try:
        camera = CameraIntrinsics.from_json(meta.get("camera"))
        spec = MarkerSpec.from_json(meta.get("marker")) if meta.get("marker") is not None else None
    except ValueError as exc:
        raise InputError(str(exc), path=meta_path) from None
    if spec is None:
        raise InputError("session.json has no 'marker' (the calibration target's spec)", path=meta_path)
    poses = read_flange_poses(capture / POSES_CSV)
    images = {int(p.stem): p for p in sorted((capture / "rgb").glob("*.png")) if p.stem.isdigit()}
    if not images:
        raise InputError("capture has no rgb/NNNNNN.png images", path=capture / "rgb")
    rejected = [(f, "poses.csv has no row for this image") for f in sorted(set(images) - set(poses))]
    missing = sorted(set(poses) - set(images))
    if missing and len(missing) == len(poses):
        raise InputError(f"no frame of {POSES_CSV} has an image (its frames {missing[:3]}..., the images "
                         f"{sorted(images)[:3]}...): the poses and images do not match", path=capture)
    rejected += [(f, "poses.csv has this frame but its image is missing") for f in missing]
    detector = MarkerDetector(spec)
    obs, detections = [], {}
    frames = sorted(set(images) & set(poses))
    for n, index in enumerate(frames):
        try:
            image = read_rgb(images[index], camera, index)
        except InputError as exc:
            rejected.append((index, exc.problem))
            continue
        det = detector.detect(image)
        detections[index] = det
        T_cm = None if det.reason is not None else pnp_pose(spec, det.ids, det.uv_px, camera)
        if det.reason is not None:
            rejected.append((index, det.reason))
        elif T_cm is None:
            rejected.append((index, "PnP failed on the detected corners"))
        else:
            obs.append(FrameObservation(index, poses[index], det.ids, det.uv_px, T_cm))
        if progress:
            progress(n + 1, len(frames))
    if len(obs) < max(config.min_frames, 3):
        raise InputError(_too_few_message(len(obs), sorted(rejected), spec, max(config.min_frames, 3)), path=capture)
    if config.joint_noise_deg > 0:
        raise InputError("a joint noise needs joint readings; with flange poses give a pose noise")
    run = calibrate_observations(obs, spec, camera, config, rejected=rejected, pose_noise=config.pose_noise_deg > 0,
                                 readings=f"{POSES_CSV} (T_base_flange, m, quaternion in x, y, z, w order)")
    run.detections = detections
    run.flange_poses = poses
    run.images = images
    run.calibration.extra["capture"] = str(capture)
    run.calibration.extra["inputs"] = "flange poses (poses.csv: T_base_flange, m, quaternion x y z w)"
    return run


def calibrate_capture(capture: str | Path, config: CalibrateConfig = CalibrateConfig(), progress=None
                      ) -> CalibrationRun:
    """Calibrate from a capture folder (joint readings, or flange poses: ``capture_inputs``); InputError (one
    line) on bad input or a calibration that fails."""
    capture = Path(capture)
    capture_mount(capture, config.mount)
    if capture_inputs(capture, config.inputs) == "poses":
        return calibrate_pose_capture(capture, config, progress)
    if config.pose_noise_deg > 0:
        raise InputError("a pose noise needs flange poses (poses.csv); with joint readings give a joint noise")
    probe = load_session(capture, need_depth=False)
    model = RobotModel(probe.robot)
    session = load_session(capture, robot_override=probe.robot, lower_limits=model.lower_limits,
                           upper_limits=model.upper_limits, need_depth=False)
    spec = marker_spec_of(session)
    obs, rejected, detections = detect_frames(session, spec, model, progress)
    if len(obs) < max(config.min_frames, 3):
        raise InputError(_too_few_message(len(obs), rejected, spec, max(config.min_frames, 3)), path=capture)
    qs = {f.index: f.q for f in session.frames}
    run = calibrate_observations(obs, spec, session.camera, config, model, qs, rejected)
    run.detections = detections
    run.session = session
    run.model = model
    run.calibration.extra["capture"] = str(capture)
    run.calibration.extra["robot"] = session.robot.name
    run.calibration.extra["inputs"] = "joint readings (joints.csv) and the robot's forward kinematics"
    return run


def write_overlays(run: CalibrationRun, out: str | Path, overwrite: bool = True) -> int:
    """Each frame with its detected corners and the final estimate's reprojection; returns images written."""
    import cv2

    from ..dataset import atomic_folder
    from .mount import chain_pose
    from .quality import draw_overlay
    from .refine import corner_model

    if (run.session is None or run.model is None) and not run.images:
        raise ValueError("overlays need the capture's images and its robot or flange poses")
    if run.session is not None and run.model is not None:
        frames = [(f.index, f.rgb, run.model.fk(f.q).T_base_flange) for f in run.session.frames]
    else:
        frames = [(i, path, run.flange_poses.get(i)) for i, path in sorted(run.images.items())]
    X, Y, cam = run.refined.X, run.refined.Y, run.camera
    mount = run.calibration.mount
    points = run.spec.object_points()
    reasons = dict(run.rejected)
    axis_m = 0.5 * min(run.spec.extent_m())
    n = 0
    with atomic_folder(out, overwrite=overwrite) as tmp:
        for index, rgb_path, T_bf in frames:
            if T_bf is None:
                continue
            try:
                rgb = read_rgb(rgb_path, run.camera, index)
            except InputError:
                continue
            A = chain_pose(mount, T_bf)
            T_cm = X @ A @ Y
            pred = corner_model(X, A, Y, points, cam, jacobians=False)["uv"]
            det = run.detections.get(index)
            rms = run.refined.frame_rms_px.get(index)
            text = f"frame {index}: " + (f"RMS {rms:.2f} px" if rms is not None else
                                               reasons.get(index, "not used"))
            img = draw_overlay(rgb, None if det is None or det.reason else det.uv_px, pred, cam, T_cm, axis_m,
                               text, rejected=index in reasons)
            write_image(tmp / f"{index:06d}.png", cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
            n += 1
    return n
