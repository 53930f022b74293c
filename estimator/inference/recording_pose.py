"""``T_camera_base`` of a fixed camera from many frames of one recording with joint readings.

A lab's camera does not move while the robot does, so every frame of a recording shares one
``T_camera_base``. One frame's keypoints pin it down poorly (5-8 nearly coplanar points, some coinciding);
a recording's frames put the same pose against FK(q) of many configurations, spread through the robot's
workspace, and the network's per-frame keypoint errors average out. This is markerless hand-eye
calibration: the result has calibration.json's shape (docs/formats.md) with ``"method": "markerless"``.

Methods (``METHODS``):

- ``hybrid`` (default): the 2D keypoints (px) and the network's depths (m) fitted together from the Kabsch
  start below, each residual over its own robust scale (1.4826 x median, re-estimated), Cauchy loss. The 2D
  keypoints fix the lateral position and the rotation well; the depths keep the distance from running off
  where the 2D keypoints are biased (PnP alone then puts the robot too far away or collapses). A bias shared
  by all of a recording's depths is kept in proportion to how well they agree with each other (the tests).
- ``pnp``: robust reprojection fit. Start from RANSAC PnP over all frames' keypoints and from the Kabsch
  fit below; then scipy ``least_squares`` over the 6-DoF pose with a Cauchy loss whose scale follows the
  residuals (reweighted), keypoints of confidence >= ``min_confidence`` only.
- ``rigid``: weighted Kabsch of all frames' FK keypoints onto the network's back-projected 3D keypoints
  (keeps the network's depth errors; the per-frame default of ``pipeline.lift``).

Uncertainty: a bootstrap over frames (resample the frames, refit from the solution), so errors shared by the
keypoints of one frame are counted once per frame, not once per keypoint. Frames are flagged as outliers when
their median residual is over ``OUTLIER_FACTOR`` times the recording's.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.errors import InputError
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.transforms import make_transform, rigid_transform, rotvec_from_matrix, transform_points

from .lifting import keypoints_base_m, points_from_depths

METHODS = ("hybrid", "pnp", "rigid")
MIN_FRAMES = 2
MIN_POINTS = 6
OUTLIER_FACTOR = 3.0
MIN_SCALE_PX = 1.0          # the robust loss's scale never drops below this (px)
MIN_SCALE_M = 0.01          # nor the depth residuals' (m)
GOOD_STD_TRANSLATION_MM = 20.0
GOOD_STD_ROTATION_DEG = 1.0


@dataclass(frozen=True)
class FrameKeypoints:
    """One frame's network keypoints (base first, then each joint: 1 + dof rows) and joint readings."""

    frame: int
    q: np.ndarray               # (dof,) rad
    keypoints_px: np.ndarray    # (1 + dof, 2), NaN = missing
    depths_m: np.ndarray        # (1 + dof,) camera z, NaN = none
    confidence: np.ndarray      # (1 + dof,) in [0, 1]


@dataclass
class RecordingPose:
    """The recording's ``T_camera_base`` and how well the frames agree on it."""

    ok: bool
    method: str
    reason: str = ""
    T_camera_base: np.ndarray | None = None
    frames: int = 0
    frames_used: list[int] = field(default_factory=list)
    frames_rejected: list[dict] = field(default_factory=list)
    keypoints_used: int = 0
    reprojection_rms_px: float | None = None
    reprojection_median_px: float | None = None
    per_frame_median_px: dict[int, float] = field(default_factory=dict)
    std_translation_mm: list[float] | None = None
    std_rotation_deg: list[float] | None = None
    verdict: str = "degenerate"
    silhouette: dict | None = None      # set by ``with_silhouette``: IoU before/after, kept, evaluations
    # other poses the fit considered (its starts, the optima it did not choose): starts for the silhouette step
    alternatives: list[np.ndarray] = field(default_factory=list)

    def joints_camera_m(self, model: RobotModel, q: np.ndarray) -> np.ndarray:
        """(1 + dof, 3) base and joints of the frame with readings ``q``, in the camera frame."""
        return transform_points(self.T_camera_base, keypoints_base_m(model, np.asarray(q, float)))

    def to_calibration_json(self) -> dict:
        """calibration.json (docs/formats.md) with this method's extensions; ``armsight label`` reads it."""
        return {"T_camera_base": None if self.T_camera_base is None else self.T_camera_base.tolist(),
                "method": "markerless", "solver": self.method,
                "reprojection_rms_px": self.reprojection_rms_px,
                "reprojection_median_px": self.reprojection_median_px,
                "frames_used": len(self.frames_used), "frames_rejected": self.frames_rejected,
                "std_translation_mm": self.std_translation_mm, "std_rotation_deg": self.std_rotation_deg,
                "verdict": self.verdict, "reason": self.reason, "silhouette": self.silhouette,
                "per_frame_median_px": {str(k): v for k, v in self.per_frame_median_px.items()}}


def with_silhouette(pose: RecordingPose, model: RobotModel, frames: list[FrameKeypoints], camera: CameraIntrinsics,
                    masks: list[np.ndarray], min_confidence: float = 0.5, **options) -> RecordingPose:
    """``pose`` refined by aligning the rendered robot to the network's ``masks`` (one per frame, at the
    camera's resolution; silhouette.py; kept when the IoU rises to at least ``options['min_iou']``, by default
    ``silhouette.MIN_IOU``: pass the model's, ``silhouette.model_gate``), with its
    reprojection figures re-measured at the new pose. The bootstrap std stays the keypoint fit's (the
    silhouette step has none of its own)."""
    from dataclasses import replace

    from .silhouette import refine_by_silhouette

    if not pose.ok:
        return pose
    options.setdefault("starts", pose.alternatives)
    found = refine_by_silhouette(model, [f.q for f in frames], masks, camera, pose.T_camera_base, **options)
    obj, img, _, _, owner, usable = _stack(model, frames, min_confidence)
    x = _x_of(found.T_camera_base)
    err = np.linalg.norm(_project(camera, x, obj) - img, axis=1)
    per_frame = {frames[i].frame: float(np.median(err[usable & (owner == i)]))
                 for i in range(len(frames)) if np.any(usable & (owner == i))}
    return replace(pose, T_camera_base=found.T_camera_base, reprojection_rms_px=float(np.sqrt(np.mean(
        err[usable] ** 2))), reprojection_median_px=float(np.median(err[usable])), per_frame_median_px=per_frame,
        silhouette={"kept": found.kept, "iou_before": found.iou_before, "iou_after": found.iou_after,
                    "iou_found": found.iou_found, "start": found.start,
                    "evaluations": found.evaluations, "frames": [frames[i].frame for i in found.frames]})


def _stack(model: RobotModel, frames: list[FrameKeypoints], min_confidence: float):
    """Stacked (obj base-frame points, img px, camera-frame back-projection placeholder rows, frame index)."""
    obj, img, depth, conf, owner = [], [], [], [], []
    for i, f in enumerate(frames):
        q = np.asarray(f.q, float).reshape(-1)
        if q.size != model.dof:
            raise InputError(f"frame {f.frame}: {q.size} joint readings, the {model.spec.name} has {model.dof} joints")
        kp = np.asarray(f.keypoints_px, float).reshape(-1, 2)
        if len(kp) != model.dof + 1:
            raise InputError(f"frame {f.frame}: {len(kp)} keypoints, want 1 + {model.dof}")
        obj.append(keypoints_base_m(model, q))
        img.append(kp)
        depth.append(np.asarray(f.depths_m, float).reshape(-1))
        conf.append(np.asarray(f.confidence, float).reshape(-1))
        owner.append(np.full(len(kp), i))
    obj, img, depth, conf, owner = map(np.concatenate, (obj, img, depth, conf, owner))
    usable = np.all(np.isfinite(img), axis=1) & (conf >= min_confidence)
    return obj, img, depth, conf, owner, usable


def _project(camera: CameraIntrinsics, x: np.ndarray, obj: np.ndarray) -> np.ndarray:
    uv, _ = cv2.projectPoints(obj.reshape(-1, 1, 3), x[:3], x[3:], camera.K, camera.dist)
    return uv.reshape(-1, 2)


def _x_of(T: np.ndarray) -> np.ndarray:
    return np.concatenate([rotvec_from_matrix(T[:3, :3]), T[:3, 3]])


def _T_of(x: np.ndarray) -> np.ndarray:
    return make_transform(Rotation.from_rotvec(x[:3]).as_matrix(), x[3:])


def _rigid(camera, obj, img, depth, conf, usable) -> np.ndarray | None:
    pts = points_from_depths(camera, img, depth)
    good = usable & np.all(np.isfinite(pts), axis=1) & (depth > 0)
    if good.sum() < 3:
        return None
    T = rigid_transform(pts[good], obj[good], np.clip(conf[good], 0.05, 1.0))
    # a few rounds of trimming: points more than 3 robust sigmas off leave the fit
    for _ in range(3):
        r = np.linalg.norm(transform_points(T, obj[good]) - pts[good], axis=1)
        keep = r <= max(3.0 * 1.4826 * np.median(r), 0.02)
        if keep.sum() < 3:
            break
        T = rigid_transform(pts[good][keep], obj[good][keep], np.clip(conf[good][keep], 0.05, 1.0))
    return T


def _ransac(camera, obj, img, threshold_px: float, iterations: int = 2000) -> np.ndarray | None:
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, camera.K, camera.dist, iterationsCount=iterations,
                                                 reprojectionError=threshold_px, confidence=0.999,
                                                 flags=cv2.SOLVEPNP_EPNP)
    except cv2.error:
        return None
    if not ok or inl is None or len(inl) < MIN_POINTS:
        return None
    return np.concatenate([np.asarray(rvec).reshape(3), np.asarray(tvec).reshape(3)])


def _robust_fit(camera, obj, img, x0: np.ndarray, scale_px: float | None = None) -> tuple[np.ndarray, float]:
    """Cauchy-loss reprojection fit from ``x0``; the loss scale is re-estimated from the residuals
    (1.4826 x median, at least MIN_SCALE_PX) unless given. Returns (x, scale used)."""
    def residuals(x):
        return (_project(camera, x, obj) - img).reshape(-1)

    x, fixed = x0.copy(), scale_px is not None
    scale = scale_px if fixed else max(1.4826 * np.median(np.linalg.norm(residuals(x).reshape(-1, 2), axis=1)),
                                       MIN_SCALE_PX)
    for _ in range(1 if fixed else 4):
        x = least_squares(residuals, x, loss="cauchy", f_scale=scale, method="trf", x_scale="jac",
                          max_nfev=200).x
        if fixed:
            break
        new = max(1.4826 * np.median(np.linalg.norm(residuals(x).reshape(-1, 2), axis=1)), MIN_SCALE_PX)
        if abs(new - scale) < 0.05 * scale:
            break
        scale = new
    return x, scale


def _hybrid_fit(camera, obj, img, depth, x0: np.ndarray, scales: tuple[float, float] | None = None):
    """Cauchy-loss fit of the 2D keypoints (px) and the network's depths (m) together, each residual over its
    own robust scale (re-estimated from the residuals unless given). Returns (x, (scale_px, scale_m))."""
    has_z = np.isfinite(depth) & (depth > 0)

    def parts(x):
        r2 = (_project(camera, x, obj) - img)
        rz = transform_points(_T_of(x), obj[has_z])[:, 2] - depth[has_z]
        return r2, rz

    def est(x):
        r2, rz = parts(x)
        return (max(1.4826 * np.median(np.linalg.norm(r2, axis=1)), MIN_SCALE_PX),
                max(1.4826 * np.median(np.abs(rz)), MIN_SCALE_M) if rz.size else 1.0)

    x, fixed = x0.copy(), scales is not None
    sp, sz = scales if fixed else est(x)
    for _ in range(1 if fixed else 4):
        def residuals(x, sp=sp, sz=sz):
            r2, rz = parts(x)
            return np.concatenate([r2.reshape(-1) / sp, rz / sz])

        x = least_squares(residuals, x, loss="cauchy", f_scale=1.0, method="trf", x_scale="jac", max_nfev=200).x
        if fixed:
            break
        nsp, nsz = est(x)
        if abs(nsp - sp) < 0.05 * sp and abs(nsz - sz) < 0.05 * sz:
            break
        sp, sz = nsp, nsz
    return x, (sp, sz)


def _hybrid_cost(camera, obj, img, depth, x, scales) -> float:
    has_z = np.isfinite(depth) & (depth > 0)
    r2 = (_project(camera, x, obj) - img).reshape(-1) / scales[0]
    rz = (transform_points(_T_of(x), obj[has_z])[:, 2] - depth[has_z]) / scales[1]
    return float(np.sum(np.log1p(r2 ** 2)) + np.sum(np.log1p(rz ** 2)))


def _cauchy_cost(camera, obj, img, x, scale) -> float:
    r = np.linalg.norm(_project(camera, x, obj) - img, axis=1) / scale
    return float(np.sum(np.log1p(r ** 2)))


def _in_front(camera, x, obj) -> bool:
    return bool(np.median(transform_points(_T_of(x), obj)[:, 2]) > 0)


def _distinct(xs: list[np.ndarray], chosen: np.ndarray) -> list[np.ndarray]:
    """``xs`` without near-copies of ``chosen`` or of each other (1 mm, 1 mrad)."""
    out: list[np.ndarray] = []
    for x in xs:
        if all(np.abs(x - y).max() > 1e-3 for y in [chosen, *out]):
            out.append(x)
    return out


def _solve(method, camera, obj, img, depth, conf, usable, threshold_px):
    """(x, robust scale, the other poses considered: starts and optima not chosen), or None."""
    rigid = _rigid(camera, obj, img, depth, conf, usable)
    if method == "rigid":
        return None if rigid is None else (_x_of(rigid), float("nan"), [])
    o, m = obj[usable], img[usable]
    starts = [s for s in (None if rigid is None else _x_of(rigid), _ransac(camera, o, m, threshold_px))
              if s is not None and _in_front(camera, s, o)]
    if method == "hybrid":
        # from the Kabsch start and from the reprojection fit's answer; the lower cost under one set of
        # scales wins (from one start alone the fit can stay in the basin of poor depths or of poor 2D)
        z = depth[usable]
        starts += [_robust_fit(camera, o, m, s)[0] for s in list(starts)]
        fits = [_hybrid_fit(camera, o, m, z, s) for s in starts]
        fits = [(x, sc) for x, sc in fits if _in_front(camera, x, o)]
        if not fits:
            return None
        ref = fits[0][1]
        x, sc = min(fits, key=lambda f: _hybrid_cost(camera, o, m, z, f[0], ref))
        return x, sc, _distinct(starts + [f[0] for f in fits], x)
    best, tried = None, list(starts)
    for s in starts:
        x, scale = _robust_fit(camera, o, m, s)
        if not _in_front(camera, x, o):
            continue
        tried.append(x)
        cost = _cauchy_cost(camera, o, m, x, threshold_px)     # one scale to compare the starts
        if best is None or cost < best[0]:
            best = (cost, x, scale)
    return None if best is None else (best[1], best[2], _distinct(tried, best[1]))


def camera_base_from_recording(model: RobotModel, frames: list[FrameKeypoints], camera: CameraIntrinsics,
                               method: str = "hybrid", min_confidence: float = 0.5, threshold_px: float = 20.0,
                               bootstrap: int = 40, seed: int = 0) -> RecordingPose:
    """One ``T_camera_base`` for all ``frames`` (one fixed camera, one robot base). ``threshold_px``:
    RANSAC's inlier threshold at the camera's resolution. Fewer than MIN_FRAMES frames or MIN_POINTS usable
    keypoints gives ``ok=False`` with a reason; frames with readings of the wrong length raise InputError."""
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if len(frames) < MIN_FRAMES:
        return RecordingPose(False, method, f"{len(frames)} frame(s); a recording pose needs {MIN_FRAMES}",
                             frames=len(frames))
    obj, img, depth, conf, owner, usable = _stack(model, frames, min_confidence)
    rejected = [{"frame": f.frame, "reason": f"no keypoint with confidence >= {min_confidence}"}
                for i, f in enumerate(frames) if not np.any(usable[owner == i])]
    if usable.sum() < MIN_POINTS:
        return RecordingPose(False, method, f"{int(usable.sum())} usable keypoints over {len(frames)} frames; "
                                            f"need {MIN_POINTS}", frames=len(frames), frames_rejected=rejected)
    solved = _solve(method, camera, obj, img, depth, conf, usable, threshold_px)
    if solved is None:
        return RecordingPose(False, method, "no pose puts the robot in front of the camera", frames=len(frames),
                             frames_rejected=rejected)
    x, scale, others = solved
    err = np.linalg.norm(_project(camera, x, obj) - img, axis=1)
    per_frame = {frames[i].frame: float(np.median(err[usable & (owner == i)]))
                 for i in range(len(frames)) if np.any(usable & (owner == i))}
    overall = float(np.median(err[usable]))
    for f, e in per_frame.items():
        if e > OUTLIER_FACTOR * max(overall, MIN_SCALE_PX):
            rejected.append({"frame": f, "reason": f"median reprojection {e:.1f} px, over {OUTLIER_FACTOR:g}x "
                                                   f"the recording's {overall:.1f} px (down-weighted, not removed)"})
    std_t, std_r = _bootstrap(method, camera, obj, img, depth, conf, usable, owner, len(frames), x, scale,
                              threshold_px, bootstrap, seed)
    verdict = "needs more poses"
    if std_t is not None and max(std_t) <= GOOD_STD_TRANSLATION_MM and max(std_r) <= GOOD_STD_ROTATION_DEG:
        verdict = "good"
    return RecordingPose(True, method, "", _T_of(x), len(frames), sorted(per_frame), rejected,
                         int(usable.sum()), float(np.sqrt(np.mean(err[usable] ** 2))), overall, per_frame,
                         std_t, std_r, verdict, alternatives=[_T_of(a) for a in others])


def _bootstrap(method, camera, obj, img, depth, conf, usable, owner, n_frames, x, scale, threshold_px,
               rounds, seed):
    """Std of translation (mm) and rotation (deg, rotvec of R_est^T R) over fits to frames resampled with
    replacement; (None, None) when ``rounds`` is 0."""
    if rounds <= 0:
        return None, None
    rng = np.random.default_rng(seed)
    T0 = _T_of(x)
    dt, dr = [], []
    for _ in range(rounds):
        pick = rng.integers(0, n_frames, n_frames)
        idx = np.concatenate([np.flatnonzero(owner == i) for i in pick])
        u = usable[idx]
        if u.sum() < MIN_POINTS:
            continue
        if method == "rigid":
            T = _rigid(camera, obj[idx], img[idx], depth[idx], conf[idx], u)
            if T is None:
                continue
        elif method == "hybrid":
            xb, _ = _hybrid_fit(camera, obj[idx][u], img[idx][u], depth[idx][u], x, scale)
            T = _T_of(xb)
        else:
            xb, _ = _robust_fit(camera, obj[idx][u], img[idx][u], x, scale)
            T = _T_of(xb)
        dt.append((T[:3, 3] - T0[:3, 3]) * 1000.0)
        dr.append(np.degrees(Rotation.from_matrix(T0[:3, :3].T @ T[:3, :3]).as_rotvec()))
    if len(dt) < 2:
        return None, None
    return np.std(dt, axis=0).tolist(), np.std(dr, axis=0).tolist()
