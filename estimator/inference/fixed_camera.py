"""One fixed camera without joint readings: one ``T_camera_base`` and one robot type for all frames of a
recording, then each frame's joint angles with that base held fixed.

A lab's camera stays where it was mounted while the robot moves, so every frame of a recording shares one
``T_camera_base`` and one robot. Lifted alone, each image fits its own base (6 extra unknowns against 5-8
keypoints) and names its own type. Here:

1. the type: the frames' type probabilities together (summed log-probabilities, each floored at
   ``TYPE_FLOOR`` so one confident wrong frame cannot veto the rest; ``recording_type``);
2. a start: the per-image kinematic fits' bases, the one most others agree with (RANSAC over frames on the
   base's position and its z axis, the parts of ``T_camera_base`` a frame determines; ``consensus``);
3. the shared fit: one pose and each frame's q fitted together to the frames' 2D keypoints and depths
   (the kinematic fit's residuals, lifting.py, robust per keypoint), frames whose residuals stay over
   ``OUTLIER_FACTOR`` times the recording's median dropped and the fit redone (``fit_shared_pose``);
4. every frame's q with that pose held fixed (``fit_joints_at_pose``: the kinematic fit with 6 fewer unknowns).

The rotation of the base about its own z axis trades off exactly with the first joint (both turn the arm
about the same axis), so that part of ``T_camera_base`` is fixed by convention (the start's); the base's
position, its z axis and every joint are not affected by it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.transforms import make_transform, rotvec_from_matrix, transform_points

from .lifting import (
    IRLS_ROUNDS,
    MIN_KEYPOINTS,
    FitProblem,
    cached_residuals,
    fit_residuals,
    keypoint_residuals,
    keypoints_base_m,
    robust_loss,
)

TYPE_FLOOR = 1e-3              # a frame's type probability counts as at least this (log evidence)
SUPPORT_M = 0.05               # two frames' bases agree within max(this, SUPPORT_FRACTION x distance) ...
SUPPORT_FRACTION = 0.1
SUPPORT_DEG = 15.0             # ... and their z axes within this angle
OUTLIER_FACTOR = 3.0           # a frame whose median residual is over this x the recording's is dropped
MIN_OUTLIER_PX = 4.0           # (never for a median under this, px)
MAX_SHARED_FRAMES = 40         # frames in the shared fit, spread over the recording; the rest only get q
MIN_FRAMES = 2                 # the outlier step never leaves fewer frames in the shared fit


@dataclass(frozen=True)
class FrameObservation:
    """One frame's network keypoints (base first, then each joint) and its own image-only fit (the start)."""

    frame: int
    keypoints_px: np.ndarray           # (1 + dof, 2), NaN = missing
    depths_m: np.ndarray               # (1 + dof,) camera z, NaN = none
    confidence: np.ndarray             # (1 + dof,) in-frame probability
    q_start: np.ndarray | None = None  # (dof,) rad, the frame's own kinematic fit
    T_start: np.ndarray | None = None  # its T_camera_base


@dataclass
class FixedCameraPose:
    """The shared ``T_camera_base`` and each frame's joint angles (rad), keyed by frame."""

    ok: bool
    reason: str = ""
    T_camera_base: np.ndarray | None = None
    q: dict[int, np.ndarray] = field(default_factory=dict)
    reprojection_median_px: dict[int, float] = field(default_factory=dict)
    shared_frames: list[int] = field(default_factory=list)    # frames the pose was fitted to
    outlier_frames: list[int] = field(default_factory=list)   # frames dropped from that fit
    support: int = 0                                          # frames agreeing with the start

    def joints_camera_m(self, model: RobotModel, frame: int) -> np.ndarray:
        """(1 + dof, 3) base and joints of ``frame`` in the camera frame (m)."""
        return transform_points(self.T_camera_base, keypoints_base_m(model, self.q[frame]))


def recording_type(type_probabilities: list[np.ndarray], robots: list[str]) -> tuple[str, dict[str, float]]:
    """The robot of all frames: the highest summed log-probability (each floored at ``TYPE_FLOOR``); with the
    mean log-probability per robot."""
    p = np.clip(np.asarray(type_probabilities, float).reshape(-1, len(robots)), TYPE_FLOOR, 1.0)
    evidence = np.log(p).mean(axis=0)
    return robots[int(np.argmax(evidence))], {r: float(e) for r, e in zip(robots, evidence)}


def _agrees(a: np.ndarray, b: np.ndarray) -> bool:
    """Two frames' ``T_camera_base`` agree on the base's position and z axis."""
    tol = max(SUPPORT_M, SUPPORT_FRACTION * float(np.linalg.norm(a[:3, 3])))
    cos = float(np.clip(a[:3, 2] @ b[:3, 2], -1.0, 1.0))
    return bool(np.linalg.norm(a[:3, 3] - b[:3, 3]) < tol and np.degrees(np.arccos(cos)) < SUPPORT_DEG)


def consensus(starts: list[np.ndarray]) -> tuple[np.ndarray, list[int]]:
    """The start pose most frames agree with (``_agrees``): that frame's rotation, the median position of
    the frames that agree; with their indices."""
    support = [[k for k, b in enumerate(starts) if _agrees(a, b)] for a in starts]
    spread = [sum(np.linalg.norm(starts[k][:3, 3] - a[:3, 3]) for k in s) for a, s in zip(starts, support)]
    best = max(range(len(starts)), key=lambda j: (len(support[j]), -spread[j]))
    T = starts[best].copy()
    T[:3, 3] = np.median([starts[k][:3, 3] for k in support[best]], axis=0)
    return T, support[best]


def _yaw_matched_q(model: RobotModel, q: np.ndarray, T_own: np.ndarray, T_shared: np.ndarray) -> np.ndarray:
    """The frame's q with its first joint turned by the yaw between its own base and the shared one, so FK
    at it, placed by ``T_shared``, shows the arm as the frame's own fit did (the yaw-joint 1 trade-off)."""
    R = T_shared[:3, :3].T @ T_own[:3, :3]
    yaw = float(np.arctan2(R[1, 0], R[0, 0]))
    target = transform_points(np.linalg.inv(T_shared) @ T_own, keypoints_base_m(model, q))
    best, best_err = q, np.inf
    for sign in (1.0, -1.0):
        cand = q.copy()
        cand[0] = np.clip(q[0] + sign * yaw, model.lower_limits[0], model.upper_limits[0])
        err = float(np.sum((keypoints_base_m(model, cand) - target) ** 2))
        if err < best_err:
            best, best_err = cand, err
    return best


def _problem(model: RobotModel, camera: CameraIntrinsics, obs: FrameObservation, q_prior: np.ndarray,
             depth_weight: float, prior_px_per_rad: float) -> FitProblem | None:
    usable = np.all(np.isfinite(obs.keypoints_px), axis=1) & (np.nan_to_num(obs.confidence) >= 0.5)
    if usable.sum() < MIN_KEYPOINTS:
        return None
    weights = np.where(usable, np.nan_to_num(obs.confidence), 0.0)
    return FitProblem(model, camera, np.where(usable[:, None], obs.keypoints_px, 0.0), obs.depths_m, weights,
                      depth_weight, q_prior, prior_px_per_rad)


def _pose_x(T: np.ndarray) -> np.ndarray:
    return np.concatenate([rotvec_from_matrix(T[:3, :3]), T[:3, 3]])


def _pose_T(x: np.ndarray) -> np.ndarray:
    return make_transform(cv2.Rodrigues(x[:3])[0], x[3:6])


def _stacked(x: np.ndarray, problems: list[FitProblem], dof: int) -> tuple[np.ndarray, np.ndarray]:
    """All frames' residuals and the Jacobian wrt x = [pose (rotvec, t), q_1, ..., q_m]."""
    res, rows = [], []
    for j, p in enumerate(problems):
        qj = x[6 + j * dof:6 + (j + 1) * dof]
        r, J = fit_residuals(np.concatenate([qj, x[:6]]), p)
        block = np.zeros((len(r), len(x)))
        block[:, :6] = J[:, dof:]
        block[:, 6 + j * dof:6 + (j + 1) * dof] = J[:, :dof]
        res.append(r)
        rows.append(block)
    return np.concatenate(res), np.vstack(rows)


def _irls(problems: list[FitProblem], x0: np.ndarray, dof: int, lower: np.ndarray, upper: np.ndarray,
          loss: str, loss_scale_px: float, max_evaluations: int) -> tuple[np.ndarray, int]:
    """Robust (per keypoint, as fit_kinematics) least squares of the stacked problem; (x, evaluations)."""
    x, evaluations, weights = x0, 0, None
    for _ in range(IRLS_ROUNDS):
        new = []
        for j, p in enumerate(problems):
            qj = x[6 + j * dof:6 + (j + 1) * dof]
            e = np.linalg.norm(keypoint_residuals(np.concatenate([qj, x[:6]]), p)[0], axis=1)
            new.append(robust_loss(loss, (e / loss_scale_px) ** 2)[1])
        if weights is not None and max(np.max(np.abs(a - b)) for a, b in zip(new, weights)) < 1e-3:
            break
        if evaluations >= max_evaluations:
            break
        weights = new
        weighted = [replace(p, weights=p.weights * w) for p, w in zip(problems, weights)]
        fun, jac = cached_residuals(lambda v: _stacked(v, weighted, dof))
        sol = least_squares(fun, x, jac=jac, bounds=(lower, upper), method="trf", tr_solver="exact",
                            max_nfev=max(1, max_evaluations - evaluations))
        x, evaluations = sol.x, evaluations + sol.nfev
    return x, evaluations


def _median_residual_px(model: RobotModel, p: FitProblem, q: np.ndarray, T: np.ndarray) -> float:
    x = np.concatenate([q, _pose_x(T)])
    e = np.linalg.norm(keypoint_residuals(x, p)[0][:, :2], axis=1)
    return float(np.median(e[p.weights > 0]))


def fit_shared_pose(model: RobotModel, frames: list[FrameObservation], camera: CameraIntrinsics, T0: np.ndarray,
                    q0: list[np.ndarray], *, depth_weight: float = 0.3, loss: str = "cauchy",
                    loss_scale_px: float = 2.0, prior_px_per_rad: float = 0.1,
                    max_evaluations: int = 100) -> tuple[np.ndarray, list[np.ndarray], list[int]]:
    """One ``T_camera_base`` and each frame's q fitted together (from ``T0``, ``q0``), then again without the
    frames whose median reprojection residual is over ``OUTLIER_FACTOR`` x the frames' median; returns
    (T, q per frame, indices of the dropped frames)."""
    dof = model.dof
    problems = [_problem(model, camera, f, q, depth_weight, prior_px_per_rad) for f, q in zip(frames, q0)]
    keep = [j for j, p in enumerate(problems) if p is not None]
    qs = [np.asarray(q, float).copy() for q in q0]
    T, dropped = T0, []
    for _ in range(2):
        x0 = np.concatenate([_pose_x(T), *[qs[j] for j in keep]])
        lower = np.concatenate([np.full(6, -np.inf), np.tile(model.lower_limits, len(keep))])
        upper = np.concatenate([np.full(6, np.inf), np.tile(model.upper_limits, len(keep))])
        x, _ = _irls([problems[j] for j in keep], np.clip(x0, lower, upper), dof, lower, upper, loss, loss_scale_px,
                     max_evaluations)
        T = _pose_T(x[:6])
        for i, j in enumerate(keep):
            qs[j] = x[6 + i * dof:6 + (i + 1) * dof]
        med = {j: _median_residual_px(model, problems[j], qs[j], T) for j in keep}
        limit = max(MIN_OUTLIER_PX, OUTLIER_FACTOR * float(np.median(list(med.values()))))
        bad = [j for j in keep if med[j] > limit]
        if not bad or len(keep) - len(bad) < MIN_FRAMES:
            break
        dropped += bad
        keep = [j for j in keep if j not in bad]
    return T, qs, sorted(dropped)


def fit_joints_at_pose(model: RobotModel, obs: FrameObservation, camera: CameraIntrinsics, T_camera_base: np.ndarray,
                       q0: np.ndarray, *, depth_weight: float = 0.3, loss: str = "cauchy", loss_scale_px: float = 2.0,
                       prior_px_per_rad: float = 0.1, max_evaluations: int = 50) -> np.ndarray | None:
    """The frame's q (rad, within the limits) with ``T_camera_base`` held fixed, from ``q0``; None where the
    frame has fewer than ``MIN_KEYPOINTS`` usable keypoints."""
    q0 = np.clip(np.asarray(q0, float), model.lower_limits, model.upper_limits)
    p = _problem(model, camera, obs, q0, depth_weight, prior_px_per_rad)
    if p is None:
        return None
    pose = _pose_x(T_camera_base)
    dof = model.dof

    def res(q, prob):
        return fit_residuals(np.concatenate([q, pose]), prob)

    q, evaluations, weights = q0, 0, None
    for _ in range(IRLS_ROUNDS):
        e = np.linalg.norm(keypoint_residuals(np.concatenate([q, pose]), p)[0], axis=1)
        new = robust_loss(loss, (e / loss_scale_px) ** 2)[1]
        if (weights is not None and np.max(np.abs(new - weights)) < 1e-3) or evaluations >= max_evaluations:
            break
        weights = new
        weighted = replace(p, weights=p.weights * weights)
        fun, jac = cached_residuals(lambda v, w=weighted: (lambda r: (r[0], r[1][:, :dof]))(res(v, w)))
        sol = least_squares(fun, q, jac=jac, bounds=(model.lower_limits, model.upper_limits), method="trf",
                            tr_solver="exact", max_nfev=max(1, max_evaluations - evaluations))
        q, evaluations = sol.x, evaluations + sol.nfev
    return q


def _spread(indices: list[int], count: int) -> list[int]:
    """At most ``count`` of ``indices``, evenly spread."""
    if len(indices) <= count:
        return list(indices)
    return [indices[int(k)] for k in np.linspace(0, len(indices) - 1, count).round()]


def loose_start(model: RobotModel, obs: FrameObservation, camera: CameraIntrinsics,
                depth_weight: float = 0.3) -> FrameObservation:
    """``obs`` with a start from the kinematic fit whatever its residuals (a frame whose own image-only fit was
    refused, e.g. fewer than 4 keypoints within its inlier threshold, still gives a start to try)."""
    from .lifting import fit_kinematics

    usable = np.nan_to_num(obs.confidence) >= 0.5
    if usable.sum() < MIN_KEYPOINTS:
        return obs
    r = fit_kinematics(model, obs.keypoints_px, camera, depths_m=obs.depths_m, confidence=obs.confidence,
                       depth_weight=depth_weight, restarts=0, max_evaluations=50, inlier_threshold_px=1e9)
    return replace(obs, q_start=r.q, T_start=r.T_camera_base) if r.ok else obs


def _joints_at(model: RobotModel, f: FrameObservation, camera: CameraIntrinsics, T: np.ndarray,
               starts: list[np.ndarray], depth_weight: float) -> tuple[np.ndarray, float] | None:
    """The frame's q at the pose ``T`` from each start, the lowest median reprojection residual (px) kept."""
    p = _problem(model, camera, f, np.zeros(model.dof), depth_weight, 0.0)
    if p is None:
        return None
    best = None
    for start in starts:
        q = fit_joints_at_pose(model, f, camera, T, start, depth_weight=depth_weight)
        err = _median_residual_px(model, p, q, T)
        if best is None or err < best[1]:
            best = (q, err)
    return best


def fixed_camera_pose(model: RobotModel, frames: list[FrameObservation], camera: CameraIntrinsics, *,
                      depth_weight: float = 0.3, max_shared_frames: int = MAX_SHARED_FRAMES, restarts: int = 4,
                      seed: int = 0) -> FixedCameraPose:
    """The shared ``T_camera_base`` of ``frames`` (one fixed camera, one robot ``model``) and each frame's q
    with it held fixed. The shared fit starts from the frames' own image-only fits (``q_start``, ``T_start``;
    a frame without one gets ``loose_start``) on the frames that agree with the consensus start; then every
    other frame's q is fitted at that pose (from its own start and ``restarts`` random ones, seeded, the lowest
    median reprojection residual kept), the frames it explains as well as the shared ones join (RANSAC's
    refit on all inliers), and the shared fit is made again on them."""
    frames = [f if f.q_start is not None and f.T_start is not None else loose_start(model, f, camera, depth_weight)
              for f in frames]
    started = [k for k, f in enumerate(frames) if f.q_start is not None and f.T_start is not None]
    if not started:
        return FixedCameraPose(False, "no frame has an image-only fit to start the shared pose from")
    T0, support = consensus([frames[k].T_start for k in started])
    support = [started[k] for k in support]
    rng = np.random.default_rng(seed)
    lo, hi = np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)

    def other_starts(f: FrameObservation, T: np.ndarray) -> list[np.ndarray]:
        own = [] if f.q_start is None else [_yaw_matched_q(model, f.q_start, f.T_start, T)]
        return own + [rng.uniform(lo, hi) for _ in range(restarts)]

    shared = _spread(support, max_shared_frames)
    q0 = [_yaw_matched_q(model, frames[k].q_start, frames[k].T_start, T0) for k in shared]
    fitted: dict[int, tuple[np.ndarray, float]] = {}
    for _ in range(2):
        fit_on = shared     # the frames this fit ran on (``shared`` moves on to the inliers below)
        T, qs, dropped = fit_shared_pose(model, [frames[k] for k in fit_on], camera, T0, q0,
                                         depth_weight=depth_weight)
        kept = [k for j, k in enumerate(fit_on) if j not in dropped]
        fitted = {k: _joints_at(model, frames[k], camera, T, [qs[fit_on.index(k)]], depth_weight) for k in kept}
        for k in range(len(frames)):
            if k not in fitted:
                fitted[k] = _joints_at(model, frames[k], camera, T, other_starts(frames[k], T), depth_weight)
        fitted = {k: v for k, v in fitted.items() if v is not None}
        limit = max(MIN_OUTLIER_PX, OUTLIER_FACTOR * float(np.median([fitted[k][1] for k in kept if k in fitted]
                                                                    or [MIN_OUTLIER_PX])))
        inliers = sorted(k for k, (_, err) in fitted.items() if err <= limit)
        if set(inliers) <= set(kept):
            break
        shared = _spread(inliers, max_shared_frames)
        T0, q0 = T, [fitted[k][0] for k in shared]
    result = FixedCameraPose(True, T_camera_base=T, shared_frames=[frames[k].frame for k in fit_on],
                             outlier_frames=[frames[fit_on[j]].frame for j in dropped], support=len(support))
    for k, (q, err) in fitted.items():
        result.q[frames[k].frame], result.reprojection_median_px[frames[k].frame] = q, err
    return result
