"""Lifting 2D keypoints to 3D with the robot's kinematics.

Two routes, as in DREAM's PnP step and the kinematic fits of RoboPEPP / HPE:

- ``pnp_with_joints``: joint readings known, so the 3D keypoints in the base frame are FK(q); RANSAC PnP
  (OpenCV, with distortion) gives ``T_camera_base``, refined on the inliers.
- ``fit_kinematics``: no readings; joint values (within limits) and the 6-DoF ``T_camera_base`` are fitted
  together to the 2D keypoints and, when given, their depths: a robust loss per keypoint (reweighted
  scipy ``least_squares``) with an analytic Jacobian (Pinocchio's joint Jacobians, OpenCV's projection and
  Rodrigues Jacobians).

Keypoints: ``1 + dof`` rows, the base frame's origin first, then the origin of each actuated joint in
registry order; pixels in OpenCV's convention (pixel centres at integers). A keypoint is missing when its row
is NaN or its confidence is below ``min_confidence``. ``T_camera_base`` maps base-frame points into the
camera (OpenCV optical) frame: ``p_camera = T_camera_base @ p_base``. Depths are camera z (m).

Joint origins do not see every joint: a joint whose rotation moves no later origin (a UR's wrist 2 and 3,
the iiwa's joint 7) is unobservable, and since the base and first joint origins lie on the first joint's
axis, that joint trades off with the camera's rotation about it. The fit keeps such joints near their start
values and says so (``q_observable``, ``warnings``); the camera-frame keypoints are unique all the same.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.errors import InputError
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.transforms import as_matrix, make_transform, rigid_transform, rotvec_from_matrix, transform_points

MODE_PNP = "pnp+joints"
MODE_FIT = "kinematic fit"
MIN_KEYPOINTS = 4                # PnP's minimum; the fit asks the same
DISTINCT_M = 1e-3                # keypoints closer than this count as one point
UNOBSERVABLE_PX_PER_RAD = 1e-2   # a joint moving no residual by more than this moves nothing
IRLS_ROUNDS = 10                 # reweightings of the robust fit, at most
FIT_FTOL = 1e-3                  # each round stops when the cost falls by less than this fraction (scipy's ftol)
NULL_SPACE_RTOL = 1e-6           # singular values under this times the largest span the null space


@dataclass(frozen=True)
class LiftResult:
    """3D keypoints lifted from one image. Arrays are None when ``ok`` is False.

    ``inliers`` marks each of the ``1 + dof`` keypoints (base first); ``reprojection_rms_px`` is the RMS 2D
    error over the inliers; ``cost`` is the fit's final robust cost, ``evaluations`` its residual evaluations
    (PnP reports neither); ``q_observable`` marks the joints the keypoints determine (fit only);
    ``warnings`` says what makes an ok result weaker (ambiguity, near-collinear keypoints, unseen joints).
    """

    ok: bool
    mode: str
    reason: str = ""
    T_camera_base: np.ndarray | None = None
    q: np.ndarray | None = None
    joints_camera_m: np.ndarray | None = None
    base_camera_m: np.ndarray | None = None
    inliers: np.ndarray | None = None
    reprojection_rms_px: float | None = None
    cost: float | None = None
    evaluations: int = 0
    q_observable: np.ndarray | None = None
    warnings: tuple[str, ...] = ()

    def to_json(self) -> dict:
        def plain(a):
            return None if a is None else np.asarray(a).tolist()

        return {"ok": self.ok, "mode": self.mode, "reason": self.reason,
                "T_camera_base": plain(self.T_camera_base), "q": plain(self.q),
                "joints_camera_m": plain(self.joints_camera_m), "base_camera_m": plain(self.base_camera_m),
                "inliers": plain(self.inliers), "reprojection_rms_px": self.reprojection_rms_px,
                "cost": self.cost, "evaluations": self.evaluations, "q_observable": plain(self.q_observable),
                "warnings": list(self.warnings)}

    @classmethod
    def from_json(cls, data: dict) -> "LiftResult":
        def arr(key, dtype=float):
            return None if data.get(key) is None else np.asarray(data[key], dtype=dtype)

        return cls(bool(data["ok"]), data["mode"], data.get("reason", ""), arr("T_camera_base"), arr("q"),
                   arr("joints_camera_m"), arr("base_camera_m"), arr("inliers", bool),
                   data.get("reprojection_rms_px"), data.get("cost"), int(data.get("evaluations", 0)),
                   arr("q_observable", bool), tuple(data.get("warnings", ())))


# ---------------------------------------------------------------------------------------------- geometry

def keypoints_base_m(model: RobotModel, q: np.ndarray) -> np.ndarray:
    """(1 + dof, 3) keypoints in the base frame at joint values ``q``: the base origin, then the joints."""
    return np.vstack([np.zeros((1, 3)), model.fk(q).joints_base_m])


def _keypoint_jacobians_base(model: RobotModel, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Keypoints (1 + dof, 3) in the base frame (the base origin first) and d p / d q, (1 + dof, 3, dof)."""
    joints, J = model.joint_position_jacobians(q)
    return np.vstack([np.zeros((1, 3)), joints]), np.concatenate([np.zeros((1, 3, model.dof)), J])


def points_from_depths(camera: CameraIntrinsics, keypoints_px: np.ndarray, depths_m: np.ndarray) -> np.ndarray:
    """(N, 3) camera-frame points from pixels (distortion removed) and their camera z (m); NaN stays NaN."""
    uv = np.asarray(keypoints_px, dtype=float).reshape(-1, 2)
    z = np.asarray(depths_m, dtype=float).reshape(-1)
    out = np.full((len(uv), 3), np.nan)
    good = np.all(np.isfinite(uv), axis=1) & np.isfinite(z)
    if np.any(good):
        xy = cv2.undistortPoints(uv[good].reshape(-1, 1, 2), camera.K, camera.dist, None, None, None,
                                 (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12)).reshape(-1, 2)
        out[good] = np.column_stack([xy, np.ones(len(xy))]) * z[good, None]
    return out


def initial_pose_from_points(model: RobotModel, points_camera_m: np.ndarray, q: np.ndarray | None = None,
                             weights: np.ndarray | None = None) -> np.ndarray:
    """``T_camera_base`` aligning FK keypoints at ``q`` (default: zero config clipped to the limits) to
    predicted camera-frame keypoints (1 + dof, 3; NaN rows skipped), by weighted Kabsch (no scale)."""
    points_camera_m = np.asarray(points_camera_m, dtype=float)
    _check_rows(model, points_camera_m, 3, "points_camera_m")
    q = _zero_config(model) if q is None else _check_q(model, q, "q")
    w = np.ones(len(points_camera_m)) if weights is None else np.asarray(weights, dtype=float).reshape(-1)
    good = np.all(np.isfinite(points_camera_m), axis=1) & np.isfinite(w) & (w > 0)
    if good.sum() < 3:
        raise InputError(f"initial_pose_from_points needs 3 points, got {int(good.sum())} finite ones")
    return rigid_transform(points_camera_m[good], keypoints_base_m(model, q)[good], w[good])


def _line_offset_m(points: np.ndarray) -> float:
    """RMS distance (m) of points from their best-fit line (0 for collinear points)."""
    centred = points - points.mean(axis=0)
    s = np.linalg.svd(centred, compute_uv=False)
    return float(np.sqrt(np.sum(s[1:] ** 2) / len(points)))


def _distinct_count(points: np.ndarray) -> int:
    """How many points remain when those within ``DISTINCT_M`` of an earlier one are merged."""
    return sum(not any(np.linalg.norm(p - r) < DISTINCT_M for r in points[:i]) for i, p in enumerate(points))


def _project(camera: CameraIntrinsics, T_camera_base: np.ndarray, points_base_m: np.ndarray) -> np.ndarray:
    rvec = rotvec_from_matrix(T_camera_base[:3, :3])
    uv, _ = cv2.projectPoints(points_base_m.reshape(-1, 1, 3), rvec, T_camera_base[:3, 3], camera.K, camera.dist)
    return uv.reshape(-1, 2)


# ------------------------------------------------------------------------------------------ input checks

def _check_rows(model: RobotModel, a: np.ndarray, cols: int | None, name: str) -> None:
    n = model.dof + 1
    want = (n, cols) if cols else (n,)
    if a.shape != want:
        raise InputError(f"{name} has shape {a.shape}; {model.spec.name} needs {want}: the base, then its "
                         f"{model.dof} joints")


def _check_q(model: RobotModel, q: np.ndarray, name: str) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    if q.shape != (model.dof,) or not np.all(np.isfinite(q)):
        raise InputError(f"{name} must be {model.dof} finite joint values for {model.spec.name}, got shape "
                         f"{q.shape}")
    return q


def _usable(model: RobotModel, keypoints_px: np.ndarray, confidence: np.ndarray | None,
            min_confidence: float) -> np.ndarray:
    """Validate keypoints (+ confidence) and return which are usable: finite, confident enough."""
    _check_rows(model, keypoints_px, 2, "keypoints_px")
    usable = np.all(np.isfinite(keypoints_px), axis=1)
    if confidence is not None:
        c = np.asarray(confidence, dtype=float)
        _check_rows(model, c, None, "confidence")
        if np.any(c < 0):
            raise InputError("confidence must not be negative")
        usable &= np.nan_to_num(c, nan=0.0) >= min_confidence
    return usable


def _zero_config(model: RobotModel) -> np.ndarray:
    return np.clip(np.zeros(model.dof), model.lower_limits, model.upper_limits)


# ------------------------------------------------------------------------------------------------ results

def _failure(mode: str, reason: str, q: np.ndarray | None = None) -> LiftResult:
    return LiftResult(False, mode, reason, q=None if q is None else np.asarray(q, dtype=float).copy())


def _solution(mode: str, camera: CameraIntrinsics, points_base_m: np.ndarray, keypoints_px: np.ndarray,
              usable: np.ndarray, T_camera_base: np.ndarray, q: np.ndarray, inlier_threshold_px: float,
              **extra) -> LiftResult:
    """A result for a found pose: camera-frame keypoints, inliers, RMS; not ok if a keypoint is behind."""
    points_camera = transform_points(T_camera_base, points_base_m)
    if np.any(points_camera[:, 2] <= 0):
        return _failure(mode, "the solution puts keypoints behind the camera", q)
    err = np.linalg.norm(_project(camera, T_camera_base, points_base_m) - keypoints_px, axis=1)
    inliers = usable & (np.nan_to_num(err, nan=np.inf) <= inlier_threshold_px)
    if inliers.sum() < MIN_KEYPOINTS:
        return _failure(mode, f"only {int(inliers.sum())} keypoints within {inlier_threshold_px} px of the "
                              f"solution; {MIN_KEYPOINTS} needed", q)
    rms = float(np.sqrt(np.mean(err[inliers] ** 2)))
    return LiftResult(True, mode, "", T_camera_base, np.asarray(q, dtype=float).copy(), points_camera[1:],
                      points_camera[0], inliers, rms, **extra)


# -------------------------------------------------------------------------------------------------- PnP

def _degeneracy(points_base_m: np.ndarray, min_line_offset_m: float) -> str:
    """Why PnP is ill-posed on these 3D points, or '' if it is not."""
    if _distinct_count(points_base_m) < MIN_KEYPOINTS:
        return (f"ill-posed: only {_distinct_count(points_base_m)} distinct keypoint positions at this q "
                f"(joint origins coincide); PnP needs {MIN_KEYPOINTS}")
    offset = _line_offset_m(points_base_m)
    if offset < min_line_offset_m:
        return (f"ill-posed: the keypoints are collinear at this q ({offset * 1e3:.1f} mm RMS off their line, "
                f"under {min_line_offset_m * 1e3:.0f} mm); the rotation about that line is unobservable")
    return ""


def _refine(camera: CameraIntrinsics, obj: np.ndarray, img: np.ndarray, rvec: np.ndarray,
            tvec: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """LM-refined pose on these correspondences and its RMS reprojection error (px)."""
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, camera.K, camera.dist, rvec.copy(), tvec.copy(), criteria)
    uv, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)
    return rvec, tvec, float(np.sqrt(np.mean(np.sum((uv.reshape(-1, 2) - img) ** 2, axis=1))))


def _pnp_on(camera: CameraIntrinsics, obj: np.ndarray, img: np.ndarray,
            starts: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray] | None:
    """Best LM refinement from the given starts and from SQPnP on all of ``obj``/``img`` (3+ points)."""
    try:
        ok, rvec, tvec = cv2.solvePnP(obj, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_SQPNP)
        if ok:
            starts = starts + [(rvec, tvec)]
    except cv2.error:
        pass
    best = None
    for rvec, tvec in starts:
        try:
            refined = _refine(camera, obj, img, rvec.reshape(3, 1), tvec.reshape(3, 1))
        except cv2.error:
            continue
        if np.isfinite(refined[2]) and (best is None or refined[2] < best[2]):
            best = refined
    return None if best is None else (best[0].reshape(3), best[1].reshape(3))


def _errors_px(camera: CameraIntrinsics, obj: np.ndarray, img: np.ndarray, rvec: np.ndarray,
               tvec: np.ndarray) -> np.ndarray:
    uv, _ = cv2.projectPoints(obj, rvec, tvec, camera.K, camera.dist)
    return np.linalg.norm(uv.reshape(-1, 2) - img, axis=1)


def _ransac_hypotheses(camera: CameraIntrinsics, obj: np.ndarray, img: np.ndarray, threshold_px: float,
                       iterations: int) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """(rvec, tvec, inlier indices) from OpenCV's classic RANSAC with AP3P hypotheses (4 points a sample;
    the default EPnP needs 5, worse odds with few keypoints) and from USAC scored by MSAC (which prefers,
    of two inlier sets of one size, the one fitting better); either may find none."""
    found = []
    try:
        ok, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, camera.K, camera.dist, iterationsCount=iterations,
                                                 reprojectionError=threshold_px, confidence=0.999,
                                                 flags=cv2.SOLVEPNP_AP3P)
        if ok and inl is not None:
            found.append((rvec, tvec, np.asarray(inl).reshape(-1)))
    except cv2.error:
        pass
    params = cv2.UsacParams()
    params.threshold, params.confidence, params.maxIterations = threshold_px, 0.999, iterations
    params.score, params.loMethod = cv2.SCORE_METHOD_MSAC, cv2.LOCAL_OPTIM_INNER_LO
    params.sampler, params.randomGeneratorState, params.isParallel = cv2.SAMPLING_UNIFORM, 0, False
    try:
        ok, _, rvec, tvec, inl = cv2.solvePnPRansac(obj, img, camera.K, camera.dist, params=params)
        if ok and inl is not None:
            found.append((rvec, tvec, np.asarray(inl).reshape(-1)))
    except cv2.error:
        pass
    return [h for h in found if len(h[2]) >= MIN_KEYPOINTS]


def _consensus(camera: CameraIntrinsics, obj: np.ndarray, img: np.ndarray, rvec: np.ndarray, tvec: np.ndarray,
               inl: np.ndarray, threshold_px: float, min_line_offset_m: float):
    """Refine on the inliers and take in the keypoints the refined pose explains, until they settle.
    Returns (rvec, tvec, inlier indices), or a reason string."""
    for _ in range(3):
        reason = _degeneracy(obj[inl], min_line_offset_m)
        if reason:
            return f"RANSAC inliers: {reason}"
        pose = _pnp_on(camera, obj[inl], img[inl], [(rvec, tvec)])
        if pose is None:
            return "PnP refinement failed on the RANSAC inliers"
        rvec, tvec = pose
        again = np.flatnonzero(_errors_px(camera, obj, img, rvec, tvec) <= threshold_px)
        if len(again) < MIN_KEYPOINTS or np.array_equal(again, inl):
            break
        inl = again
    return rvec, tvec, inl


def _mirror_poses(camera: CameraIntrinsics, obj: np.ndarray, img: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Both poses IPPE finds for the points flattened onto their best-fit plane, LM-refined on the real
    points: a near-planar arm (its joints in one vertical plane) has a second, mirrored pose that fits
    almost as well once the keypoints are noisy."""
    centred = obj - obj.mean(axis=0)
    normal = np.linalg.svd(centred)[2][2]
    flat = obj - np.outer(centred @ normal, normal)
    try:
        _, rvecs, tvecs, _ = cv2.solvePnPGeneric(flat, img, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE)
    except cv2.error:
        return []
    poses = []
    for rvec, tvec in zip(rvecs, tvecs):
        try:
            rvec, tvec, _ = _refine(camera, obj, img, np.asarray(rvec).reshape(3, 1), np.asarray(tvec).reshape(3, 1))
        except cv2.error:
            continue
        poses.append((rvec.reshape(3), tvec.reshape(3)))
    return poses


def pnp_with_joints(model: RobotModel, q: np.ndarray, keypoints_px: np.ndarray, camera: CameraIntrinsics,
                    confidence: np.ndarray | None = None, *, min_confidence: float = 0.5,
                    ransac_threshold_px: float = 8.0, ransac_iterations: int = 500,
                    min_line_offset_m: float = 0.01, ambiguity_px: float = 1.0) -> LiftResult:
    """``T_camera_base`` from the keypoints and FK at the joint readings ``q``.

    RANSAC over keypoints with confidence >= ``min_confidence`` (OpenCV's classic RANSAC with AP3P and
    USAC with MSAC scoring), then SQPnP and Levenberg-Marquardt (with distortion) on the inliers, re-taking
    keypoints the refined pose explains; the hypothesis with the lower MSAC cost wins. Degenerate input
    (under 4 usable keypoints, coinciding or collinear joint origins, RANSAC failure, keypoints behind the
    camera) gives ``ok=False`` and a reason, not an exception; arrays of the wrong shape raise InputError.
    A second pose within ``ambiguity_px`` RMS that puts a keypoint over 5 cm away (the mirror image of a
    near-planar arm) is reported in ``warnings``. Joints are FK(q) moved by the pose, so they keep the
    robot's geometry; with 1.5 px noise and 5-8 keypoints 2-3 m away, expect errors of a few cm.
    """
    q = _check_q(model, q, "q")
    keypoints_px = np.asarray(keypoints_px, dtype=float)
    usable = _usable(model, keypoints_px, confidence, min_confidence)
    notes = () if np.all(model.within_limits(q)) else ("q lies outside the joint limits",)
    if usable.sum() < MIN_KEYPOINTS:
        return _failure(MODE_PNP, f"only {int(usable.sum())} usable keypoints (finite, confidence >= "
                                  f"{min_confidence}); PnP needs {MIN_KEYPOINTS}", q)
    points_base = keypoints_base_m(model, q)
    reason = _degeneracy(points_base[usable], min_line_offset_m)
    if reason:
        return _failure(MODE_PNP, reason, q)
    idx = np.flatnonzero(usable)
    obj, img = points_base[idx].copy(), keypoints_px[idx].copy()
    hypotheses = _ransac_hypotheses(camera, obj, img, ransac_threshold_px, ransac_iterations)
    if not hypotheses:
        return _failure(MODE_PNP, f"RANSAC found no pose with {MIN_KEYPOINTS} keypoints within "
                                  f"{ransac_threshold_px} px", q)
    best, reason = None, ""
    for rvec, tvec, inl in hypotheses:
        found = _consensus(camera, obj, img, rvec, tvec, inl, ransac_threshold_px, min_line_offset_m)
        if isinstance(found, str):
            reason = found
            continue
        cost = np.sum(np.minimum(_errors_px(camera, obj, img, found[0], found[1]), ransac_threshold_px) ** 2)
        if best is None or cost < best[0]:
            best = (cost, *found)
    if best is None:
        return _failure(MODE_PNP, reason, q)
    _, rvec, tvec, inl = best

    def rms(pose):
        return float(np.sqrt(np.mean(_errors_px(camera, obj[inl], img[inl], *pose) ** 2)))

    def T_of(pose):
        return make_transform(cv2.Rodrigues(pose[0])[0], pose[1])

    chosen, mirrors = (rvec, tvec), _mirror_poses(camera, obj[inl], img[inl])
    mirrors = [m for m in mirrors if np.all(transform_points(T_of(m), points_base)[:, 2] > 0)]
    for other in mirrors:
        if rms(other) < rms(chosen) - 1e-9:
            chosen = other
    T = T_of(chosen)
    result = _solution(MODE_PNP, camera, points_base, keypoints_px, usable, T, q, ransac_threshold_px)
    if not result.ok:
        return result
    for other in mirrors:
        moved_m = np.linalg.norm(transform_points(T_of(other), points_base) - transform_points(T, points_base), axis=1)
        if moved_m.max() > 0.05 and rms(other) < rms(chosen) + ambiguity_px:
            notes += (f"ambiguous: a mirrored pose fits the inliers within {rms(other) - rms(chosen):.2f} px "
                      f"RMS and moves keypoints up to {moved_m.max() * 100:.0f} cm",)
            break
    offset = _line_offset_m(points_base[result.inliers])
    if offset < 3 * min_line_offset_m:
        notes += (f"keypoints nearly collinear ({offset * 1e3:.0f} mm RMS off their line): the rotation "
                  f"about it is weakly constrained",)
    return LiftResult(**{**result.__dict__, "warnings": notes})


# ------------------------------------------------------------------------------------------ kinematic fit

@dataclass(frozen=True)
class FitProblem:
    """What the fit's residuals need. x = [q (dof), rotvec of R_camera_base (3), t_camera_base (3)]."""

    model: RobotModel
    camera: CameraIntrinsics
    keypoints_px: np.ndarray    # (1 + dof, 2)
    depths_m: np.ndarray        # (1 + dof,), NaN where none
    weights: np.ndarray         # (1 + dof,), 0 where unused
    depth_weight: float
    q_prior: np.ndarray         # (dof,) the start q
    prior_px_per_rad: float


def keypoint_residuals(x: np.ndarray, p: FitProblem) -> tuple[np.ndarray, np.ndarray]:
    """Per keypoint (u, v, depth) residuals (px; depth as px-equivalent, 0 without a depth), (1 + dof, 3),
    unweighted, and their analytic Jacobian wrt x, (1 + dof, 3, dof + 6).

    uv = project(R p_b(q) + t): OpenCV's projectPoints gives d uv / d rvec and d uv / d t, and
    d uv / d p_camera = d uv / d t, so d uv / d q = (d uv / d t) R J_b(q). Depth z = (R p_b + t)_z uses
    the Rodrigues Jacobian d R / d rvec.
    """
    n = p.model.dof
    q, rvec, tvec = x[:n], x[n:n + 3], x[n + 3:]
    points_b, J_b = _keypoint_jacobians_base(p.model, q)
    R, dR_drvec = cv2.Rodrigues(rvec)                   # dR_drvec[i] = d R.ravel() / d rvec_i
    uv, J_proj = cv2.projectPoints(points_b.reshape(-1, 1, 3), rvec, tvec, p.camera.K, p.camera.dist)
    k = len(points_b)
    J_proj = J_proj.reshape(k, 2, -1)
    duv_dt = J_proj[:, :, 3:6]
    E = np.zeros((k, 3))
    J = np.zeros((k, 3, n + 6))
    E[:, :2] = uv.reshape(k, 2) - p.keypoints_px
    J[:, :2] = np.concatenate([np.einsum("kij,jl,klm->kim", duv_dt, R, J_b), J_proj[:, :, 0:3], duv_dt], axis=2)
    has_depth = np.isfinite(p.depths_m)
    if np.any(has_depth):
        scale = np.where(has_depth, p.depth_weight * p.camera.fx / np.where(has_depth, p.depths_m, 1.0), 0.0)
        z = points_b @ R[2] + tvec[2]
        dz = np.concatenate([np.einsum("j,kjm->km", R[2], J_b), points_b @ dR_drvec[:, 6:9].T,
                             np.tile([0.0, 0.0, 1.0], (k, 1))], axis=1)
        E[:, 2] = np.where(has_depth, z - np.where(has_depth, p.depths_m, 0.0), 0.0) * scale
        J[:, 2] = dz * scale[:, None]
    return E, J


def fit_residuals(x: np.ndarray, p: FitProblem) -> tuple[np.ndarray, np.ndarray]:
    """The least-squares residuals: keypoint residuals times sqrt(weight) (weighted least squares), over
    the keypoints with weight > 0 (depth rows only where a depth is given), then the prior on q."""
    n = p.model.dof
    E, J = keypoint_residuals(x, p)
    rows = np.zeros(E.shape, dtype=bool)
    rows[:, :2] = (p.weights > 0)[:, None]
    rows[:, 2] = (p.weights > 0) & np.isfinite(p.depths_m)
    sw = np.sqrt(p.weights)
    res, jac = (E * sw[:, None])[rows], (J * sw[:, None, None])[rows]
    if p.prior_px_per_rad > 0:
        res = np.concatenate([res, p.prior_px_per_rad * (x[:n] - p.q_prior)])
        jac = np.vstack([jac, np.hstack([p.prior_px_per_rad * np.eye(n), np.zeros((n, 6))])])
    return res, jac


def cached_residuals(residuals_and_jacobian):
    """(fun, jac) for scipy's least_squares from one function of x giving both: each x is evaluated once
    (scipy asks for the Jacobian at an x whose residuals it has just computed)."""
    last: dict = {}

    def both(x: np.ndarray):
        key = x.tobytes()
        if last.get("key") != key:
            last["key"], last["value"] = key, residuals_and_jacobian(x)
        return last["value"]

    return (lambda x: both(x)[0]), (lambda x: both(x)[1])


def robust_loss(loss: str, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's loss rho(z) and its derivative (the IRLS weight) at z = (residual / scale)^2."""
    if loss == "linear":
        return z, np.ones_like(z)
    if loss == "huber":
        return np.where(z <= 1, z, 2 * np.sqrt(z) - 1), np.where(z <= 1, 1.0, 1 / np.sqrt(np.maximum(z, 1)))
    if loss == "soft_l1":
        return 2 * (np.sqrt(1 + z) - 1), 1 / np.sqrt(1 + z)
    if loss == "cauchy":
        return np.log1p(z), 1 / (1 + z)
    raise InputError(f"loss must be one of linear, huber, soft_l1, cauchy; got '{loss}'")


@dataclass(frozen=True)
class _Fit:
    x: np.ndarray
    cost: float          # robust cost: 0.5 * sum_k weight_k * scale^2 * rho(|e_k|^2 / scale^2) + prior
    converged: bool
    evaluations: int


def _fit_start_pose(problem: FitProblem, q0: np.ndarray, init_T: np.ndarray | None) -> np.ndarray | None:
    """x0's pose part: the given T, else Kabsch on the depth-lifted points, else PnP against FK(q0)."""
    if init_T is not None:
        T = init_T
    else:
        use = problem.weights > 0
        points_b = keypoints_base_m(problem.model, q0)
        if np.sum(use & np.isfinite(problem.depths_m)) >= 3:
            pts = points_from_depths(problem.camera, problem.keypoints_px, np.where(use, problem.depths_m, np.nan))
            T = initial_pose_from_points(problem.model, pts, q0, problem.weights)
        else:
            pose = _pnp_on(problem.camera, points_b[use], problem.keypoints_px[use], [])
            if pose is None:
                return None
            T = make_transform(cv2.Rodrigues(pose[0])[0], pose[1])
    return np.concatenate([rotvec_from_matrix(T[:3, :3]), T[:3, 3]])


def _solve(problem: FitProblem, x0: np.ndarray, lower: np.ndarray, upper: np.ndarray, loss: str,
           loss_scale_px: float, max_evaluations: int) -> _Fit:
    """Iteratively reweighted least squares: each keypoint's weight is rho'(|e_k|^2 / scale^2) of its whole
    residual (u, v, depth), scipy's loss formulas applied per keypoint (scipy's own ``loss`` acts on each
    component, and lets a fit half-explain an outlier keypoint by moving joints); inside, scipy's trust
    region least squares with the q bounds. Stops when the weights settle or after ``max_evaluations``."""
    x, evaluations, weights, converged = x0, 0, None, False
    for _ in range(IRLS_ROUNDS):
        e = np.linalg.norm(keypoint_residuals(x, problem)[0], axis=1)
        new = robust_loss(loss, (e / loss_scale_px) ** 2)[1]
        if weights is not None and np.max(np.abs(new - weights)) < 1e-3:
            converged = True
            break
        if evaluations >= max_evaluations:
            break
        weights = new
        weighted = replace(problem, weights=problem.weights * weights)
        fun, jac = cached_residuals(lambda v: fit_residuals(v, weighted))
        sol = least_squares(fun, x, jac=jac, bounds=(lower, upper), method="trf", tr_solver="exact",
                            max_nfev=max_evaluations - evaluations, ftol=FIT_FTOL)
        x, evaluations = sol.x, evaluations + sol.nfev
        if loss == "linear":
            converged = sol.status > 0
            break
    return _Fit(x, _robust_cost(problem, x, loss, loss_scale_px), converged, evaluations)


def _robust_cost(problem: FitProblem, x: np.ndarray, loss: str, loss_scale_px: float) -> float:
    e = np.linalg.norm(keypoint_residuals(x, problem)[0], axis=1)
    rho = robust_loss(loss, (e / loss_scale_px) ** 2)[0] * loss_scale_px ** 2
    prior = problem.prior_px_per_rad * (x[:problem.model.dof] - problem.q_prior)
    return float(0.5 * np.sum(problem.weights * rho) + 0.5 * np.sum(prior ** 2))


def _observability(model: RobotModel, problem: FitProblem, x: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
    """Which joints the keypoints determine at ``x`` (the data Jacobian's null space has no component
    along them), with a warning per undetermined joint and for a non-unique ``T_camera_base``."""
    n = model.dof
    J = fit_residuals(x, replace(problem, prior_px_per_rad=0.0))[1]
    _, s, Vt = np.linalg.svd(J)
    rank = int(np.sum(s > NULL_SPACE_RTOL * s[0]))
    null = Vt[rank:]
    observable = np.linalg.norm(null[:, :n], axis=0) < 1e-3
    moves_none = np.linalg.norm(J[:, :n], axis=0) < UNOBSERVABLE_PX_PER_RAD
    notes = tuple(f"{model.spec.joints[j]} " + ("moves no keypoint here" if moves_none[j] else
                  "trades off with other joints or the camera pose here") + ": kept near its start value"
                  for j in np.flatnonzero(~observable))
    if np.any(np.linalg.norm(null[:, n:], axis=1) > 1e-3):
        notes += ("T_camera_base is not unique: part of it trades off with joint values (e.g. the first "
                  "joint against the rotation about the base's z axis); the camera-frame keypoints are",)
    return observable, notes


def _pose_from_x(x: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
    return x[:n].copy(), make_transform(cv2.Rodrigues(x[n:n + 3])[0], x[n + 3:])


def fit_kinematics(model: RobotModel, keypoints_px: np.ndarray, camera: CameraIntrinsics,
                   depths_m: np.ndarray | None = None, init_q: np.ndarray | None = None,
                   init_T_camera_base: np.ndarray | None = None, confidence: np.ndarray | None = None, *,
                   min_confidence: float = 0.5, depth_weight: float = 0.3, loss: str = "cauchy",
                   loss_scale_px: float = 2.0, inlier_threshold_px: float = 8.0, prior_px_per_rad: float = 0.1,
                   restarts: int | None = None, seed: int = 0, max_evaluations: int = 200) -> LiftResult:
    """Joint values q (within the limits) and ``T_camera_base`` fitted to the 2D keypoints (+ depths).

    Residuals per keypoint: the 2D error (px) and, with a depth, the camera-z error e (m) at measured depth
    z as ``depth_weight * fx * e / z`` px, what a lateral error of ``depth_weight * e`` would cost (1 trusts
    a depth as much as the 2D keypoint; the default 0.3, a depth head about three times less precise);
    weighted by confidence when given. ``loss`` (scipy's 'cauchy', 'soft_l1', 'huber' or 'linear', scale
    ``loss_scale_px``) acts on each keypoint's whole residual; Cauchy is the default because it rejected
    80 px outliers where soft_l1 let joints bend towards them. Keypoints then over ``inlier_threshold_px``
    are dropped and the fit redone. A weak prior, ``prior_px_per_rad`` px per rad from the start q, pins
    joints the keypoints cannot see (``q_observable``); the second pass re-centres it on the first pass's q.

    Starts: ``init_q`` (default: zero config, clipped) plus ``restarts`` random q within the limits (seeded;
    default 0 with ``init_q``, 4 without); the pose from ``init_T_camera_base``, else Kabsch on the
    depth-lifted keypoints, else PnP against FK at the start q. The lowest final robust cost wins.
    With depths, four restarts found every test scene from no start at all. Without depths, each link's
    tilt towards or away from the camera is a two-fold ambiguity and the distance is weakly determined:
    from exact keypoints a UR5 converges from q within 0.3 rad of the truth (0.5 rad: 28 of 30 scenes),
    the iiwa only within about 0.1 rad; with 1.5 px noise expect errors of decimetres.
    ``max_evaluations`` bounds the residual evaluations from each start, reweightings included.
    """
    keypoints_px = np.asarray(keypoints_px, dtype=float)
    usable = _usable(model, keypoints_px, confidence, min_confidence)
    n = model.dof
    if depths_m is None:
        depths = np.full(n + 1, np.nan)
    else:
        depths = np.asarray(depths_m, dtype=float)
        _check_rows(model, depths, None, "depths_m")
        if np.any(depths <= 0):
            raise InputError("depths_m must be positive (camera z, m); use NaN for a missing depth")
    if init_T_camera_base is not None:
        try:
            init_T_camera_base = as_matrix(init_T_camera_base, "init_T_camera_base")
        except ValueError as exc:
            raise InputError(str(exc)) from None
    robust_loss(loss, np.zeros(1))    # InputError for an unknown loss
    if depth_weight < 0 or loss_scale_px <= 0 or prior_px_per_rad < 0:
        raise InputError("depth_weight and prior_px_per_rad must be >= 0, loss_scale_px > 0")
    if usable.sum() < MIN_KEYPOINTS:
        return _failure(MODE_FIT, f"only {int(usable.sum())} usable keypoints (finite, confidence >= "
                                  f"{min_confidence}); the fit needs {MIN_KEYPOINTS}")
    weights = np.where(usable, 1.0 if confidence is None else np.nan_to_num(np.asarray(confidence, float)), 0.0)

    lo_q, hi_q = model.lower_limits, model.upper_limits
    first = _zero_config(model) if init_q is None else np.clip(_check_q(model, init_q, "init_q"), lo_q, hi_q)
    rng = np.random.default_rng(seed)
    count = (4 if init_q is None else 0) if restarts is None else restarts
    sample_lo, sample_hi = np.maximum(lo_q, -np.pi), np.minimum(hi_q, np.pi)
    seeds = [first] + [rng.uniform(sample_lo, sample_hi) for _ in range(count)]
    lower = np.concatenate([lo_q, np.full(6, -np.inf)])
    upper = np.concatenate([hi_q, np.full(6, np.inf)])
    base_problem = FitProblem(model, camera, np.where(usable[:, None], keypoints_px, 0.0), depths, weights,
                               depth_weight, first, prior_px_per_rad)

    best, problem, evaluations = None, base_problem, 0
    for q0 in seeds:
        seeded = replace(base_problem, q_prior=q0)
        pose0 = _fit_start_pose(seeded, q0, init_T_camera_base)
        if pose0 is None:
            continue
        try:
            sol = _solve(seeded, np.concatenate([q0, pose0]), lower, upper, loss, loss_scale_px, max_evaluations)
        except (np.linalg.LinAlgError, cv2.error):
            continue
        evaluations += sol.evaluations
        if best is None or sol.cost < best.cost:
            best, problem = sol, seeded
    if best is None:
        return _failure(MODE_FIT, "no start gave a pose to fit from (PnP failed at every start q)")

    # second pass from the best start: without the keypoints it leaves over the threshold, and with the
    # prior re-centred on its q, which takes the prior's pull off the joints the keypoints determine
    q, T = _pose_from_x(best.x, n)
    err = np.linalg.norm(_project(camera, T, keypoints_base_m(model, q)) - keypoints_px, axis=1)
    outliers = usable & ~(err <= inlier_threshold_px)
    keep = np.where(outliers, 0.0, weights) if usable.sum() - outliers.sum() >= MIN_KEYPOINTS else weights
    refit = replace(problem, weights=keep, q_prior=q)
    try:
        sol = _solve(refit, best.x, lower, upper, loss, loss_scale_px, max_evaluations)
        evaluations += sol.evaluations
        best, problem = sol, refit
    except (np.linalg.LinAlgError, cv2.error):
        pass
    q, T = _pose_from_x(best.x, n)

    observable, notes = _observability(model, problem, best.x)
    if not best.converged:
        notes += ("the robust fit had not settled when its evaluation or reweighting limit was reached",)
    return _solution(MODE_FIT, camera, keypoints_base_m(model, q), keypoints_px, usable, T, q,
                     inlier_threshold_px, cost=float(best.cost), evaluations=int(evaluations),
                     q_observable=observable, warnings=notes)
