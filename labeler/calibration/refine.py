"""Reprojection refinement of hand-eye calibration with gtsam (gtsam lives behind this module).

Both mounts are one model (mount.py): ``T_camera_target_i = X @ A_i @ Y`` with A_i known per frame (eye-to-hand:
``X = T_camera_base``, ``A_i = T_base_flange_i``, ``Y = T_flange_marker``; eye-in-hand: ``X = T_camera_flange``,
``A_i = T_flange_base_i``, ``Y = T_base_target``). Unknowns: X and Y (gtsam Pose3, tangent [rotation,
translation] in the body frame: ``X' = X @ Exp(xi)``), optionally the pinhole intrinsics (fx, fy, cx, cy) and
per-frame joint errors ``dq`` (rad, prior sigma = the joint noise; FK linearised at the reading:
``T_base_flange(q + dq) ~ T_base_flange(q) @ Exp(J dq)``, carried over to A_i by mount.chain_jacobian). One
factor per detected corner per frame: ``uv = project(X @ A_i @ Y @ p_target)`` against the detected corner,
robust Huber noise.
Every closed-form start is first polished by a few vectorised Levenberg-Marquardt steps (cheap), and gtsam's
Levenberg-Marquardt refines the lowest-cost one(s) (``n_starts``; lowest final cost kept); frames whose residuals
are improbable under the estimated corner noise are rejected worst-first and the solve repeated; the
covariance comes from gtsam's Marginals with the corner sigma re-estimated from the residuals.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import cv2
import gtsam
import numpy as np
from scipy.stats import chi2

from ..camera import CameraIntrinsics
from .handeye import HandEye
from .mount import EYE_TO_HAND, chain_jacobian, chain_pose

KEY_X = gtsam.symbol("x", 0)   # T_camera_base (eye-to-hand) or T_camera_flange (eye-in-hand)
KEY_Y = gtsam.symbol("y", 0)   # T_flange_marker or T_base_target
KEY_K = gtsam.symbol("k", 0)   # fx, fy, cx, cy


def _key_dq(i: int) -> int:
    return gtsam.symbol("q", i)


class RefineError(ValueError):
    """The refinement cannot produce a result (did not converge, too few frames left)."""


@dataclass
class FrameObservation:
    """One usable frame: flange pose (base <- flange), detected corners, the mount, and what the options need."""

    frame: int
    T_base_flange: np.ndarray            # (4, 4)
    ids: np.ndarray                      # (N,) corner ids (rows of the spec's object points)
    uv_px: np.ndarray                    # (N, 2)
    T_camera_marker: np.ndarray | None = None   # PnP pose of the target (closed-form starts only)
    flange_jacobian: np.ndarray | None = None   # (6, dof) body [rot, trans] dT_base_flange/dq (joint noise)
    mount: str = EYE_TO_HAND

    @property
    def T_chain(self) -> np.ndarray:
        """A_i of ``T_camera_target = X @ A_i @ Y`` (mount.py)."""
        return chain_pose(self.mount, self.T_base_flange)

    @property
    def chain_jacobian(self) -> np.ndarray | None:
        """Body-tangent derivative of A_i w.r.t. the frame's joint (or pose) errors."""
        if self.flange_jacobian is None:
            return None
        return chain_jacobian(self.mount, self.T_base_flange, self.flange_jacobian)


@dataclass(frozen=True)
class RefineOptions:
    sigma_px: float = 0.5            # nominal corner sigma to start with (re-estimated from the residuals)
    huber_k: float = 1.345
    max_iterations: int = 100
    n_starts: int = 1                # polished closed-form starts refined by gtsam (lowest cost first)
    refine_intrinsics: bool = False
    joint_noise_rad: float = 0.0     # > 0: joint readings are measurements with this sigma
    outlier_probability: float = 1e-4   # a frame is an outlier if its chi-square tail probability is below
    min_outlier_px: float = 1.0      # ... and its RMS exceeds this (detector/model bias is not an outlier)
    max_outlier_fraction: float = 0.3
    reject_outliers: bool = True


@dataclass
class RefineResult:
    """The refined estimate (X, Y of mount.py), its covariance and the per-frame residuals."""

    X: np.ndarray
    Y: np.ndarray
    camera: CameraIntrinsics
    covariance: np.ndarray | None       # (12, 12) [X rot, X trans, Y rot, Y trans] body; (16, 16) with intrinsics
    sigma_px: float                     # corner noise estimated from the residuals
    rms_px: float
    frame_rms_px: dict[int, float]
    used: list[int]
    rejected: list[tuple[int, str]] = field(default_factory=list)
    start: str = ""
    start_costs: dict[str, float] = field(default_factory=dict)
    iterations: int = 0
    joint_errors_rad: dict[int, np.ndarray] = field(default_factory=dict)
    covariance_error: str = ""


def _pose_tangent_jacobian(Jp: np.ndarray, R: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 2, 6): ``Jp @ d(R (p + w x p + v) + t)/d[w, v]`` at 0, for points p in the pose's child frame
    (``-Jp R [p]x`` row by row is ``p x (Jp R)_row``)."""
    JpR = Jp @ R
    p = points[:, None, :]
    cross = np.stack([p[..., 1] * JpR[..., 2] - p[..., 2] * JpR[..., 1],
                      p[..., 2] * JpR[..., 0] - p[..., 0] * JpR[..., 2],
                      p[..., 0] * JpR[..., 1] - p[..., 1] * JpR[..., 0]], axis=-1)
    return np.concatenate([cross, JpR], axis=2)


def with_intrinsics(camera: CameraIntrinsics, k: np.ndarray) -> CameraIntrinsics:
    return replace(camera, fx=float(k[0]), fy=float(k[1]), cx=float(k[2]), cy=float(k[3]))


def corner_model(X: np.ndarray, A: np.ndarray, Y: np.ndarray, points_marker_m: np.ndarray,
                 camera: CameraIntrinsics, A_jacobian: np.ndarray | None = None, jacobians: bool = True
                 ) -> dict:
    """Projections of target points ``X @ A @ Y @ p`` and their Jacobians (per point, 2 x k).

    Returns ``uv`` (N, 2), ``valid`` (N,) (in front of the camera), ``J_X``, ``J_Y`` (N, 2, 6) w.r.t. the body
    tangents of ``X`` and ``Y``, ``J_K`` (N, 2, 4) w.r.t. (fx, fy, cx, cy), and ``J_dq`` (N, 2, dof) when
    ``A_jacobian`` (A's body-tangent derivative w.r.t. dq) is given."""
    P = np.asarray(points_marker_m, dtype=float).reshape(-1, 3)
    y_f = P @ Y[:3, :3].T + Y[:3, 3]                  # Y's parent frame (flange / base)
    q_b = y_f @ A[:3, :3].T + A[:3, 3]               # X's child frame (base / flange)
    p_c = q_b @ X[:3, :3].T + X[:3, 3]               # camera frame
    valid = p_c[:, 2] > 1e-6
    uv, jac = cv2.projectPoints(np.where(valid[:, None], p_c, [0.0, 0.0, 1.0]).reshape(-1, 1, 3),
                                np.zeros(3), np.zeros(3), camera.K, camera.dist)
    if not jacobians:
        return {"uv": uv.reshape(-1, 2), "valid": valid}
    jac = jac.reshape(len(P), 2, -1)
    Jp = jac[:, :, 3:6]                               # d uv / d p_camera (tvec column block)
    R_X = X[:3, :3]
    R_XA = R_X @ A[:3, :3]
    out = {"uv": uv.reshape(-1, 2), "valid": valid,
           "J_X": _pose_tangent_jacobian(Jp, R_X, q_b),
           "J_Y": _pose_tangent_jacobian(Jp, R_XA @ Y[:3, :3], P),
           "J_K": jac[:, :, 6:10]}
    if A_jacobian is not None:
        out["J_dq"] = _pose_tangent_jacobian(Jp, R_XA, y_f) @ A_jacobian
    return out


def information_matrix(X: np.ndarray, Y: np.ndarray, T_chains: list[np.ndarray], points: list[np.ndarray],
                       camera: CameraIntrinsics, sigma_px: float, intrinsics: bool = False) -> np.ndarray:
    """(12, 12) Fisher information of [X, Y] body tangents from the corners ``points[i]`` (target frame) seen
    at chain poses ``T_chains[i]`` (A_i), with isotropic corner noise ``sigma_px`` (Gauss-Newton Hessian);
    (16, 16) with ``intrinsics`` (fx, fy, cx, cy last)."""
    n = 16 if intrinsics else 12
    info = np.zeros((n, n))
    for T, P in zip(T_chains, points):
        m = corner_model(X, T, Y, P, camera)
        blocks = [m["J_X"], m["J_Y"]] + ([m["J_K"]] if intrinsics else [])
        J = np.concatenate(blocks, axis=2)[m["valid"]].reshape(-1, n)
        info += J.T @ J
    return info / sigma_px ** 2


def frame_residuals(obs: list[FrameObservation], object_points: np.ndarray, X: np.ndarray, Y: np.ndarray,
                    camera: CameraIntrinsics, joint_errors: dict[int, np.ndarray] | None = None
                    ) -> dict[int, np.ndarray]:
    """Per frame: (N, 2) residuals (predicted - detected, px); a point behind the camera counts 1e3 px."""
    out = {}
    for o in obs:
        A = o.T_chain
        if joint_errors and o.frame in joint_errors and o.flange_jacobian is not None:
            A = A @ gtsam.Pose3.Expmap(o.chain_jacobian @ joint_errors[o.frame]).matrix()
        m = corner_model(X, A, Y, object_points[o.ids], camera, jacobians=False)
        r = m["uv"] - o.uv_px
        r[~m["valid"]] = 1e3
        out[o.frame] = r
    return out


def _corner_factor(noise, keys: list[int], A: np.ndarray, P: np.ndarray, uv_obs: np.ndarray,
                   camera: CameraIntrinsics, refine_k: bool, J_A: np.ndarray | None):
    def error(this, values, H):
        X = values.atPose3(KEY_X).matrix()
        Y = values.atPose3(KEY_Y).matrix()
        cam = with_intrinsics(camera, values.atVector(KEY_K)) if refine_k else camera
        A_eff = A
        if J_A is not None:
            dq = values.atVector(keys[-1])
            A_eff = A @ gtsam.Pose3.Expmap(J_A @ dq).matrix()
        m = corner_model(X, A_eff, Y, P, cam, J_A, jacobians=H is not None)
        if not m["valid"][0]:
            # behind the camera (gtsam would raise a cheirality error): a constant large residual
            if H is not None:
                for i, k in enumerate(keys):
                    H[i] = np.zeros((2, 6 if k in (KEY_X, KEY_Y) else (4 if k == KEY_K else J_A.shape[1])),
                                    order="F")
            return np.array([1e3, 1e3])
        if H is not None:
            H[0] = np.asfortranarray(m["J_X"][0])
            H[1] = np.asfortranarray(m["J_Y"][0])
            i = 2
            if refine_k:
                H[i] = np.asfortranarray(m["J_K"][0])
                i += 1
            if J_A is not None:
                H[i] = np.asfortranarray(m["J_dq"][0])
        return m["uv"][0] - uv_obs

    return gtsam.CustomFactor(noise, keys, error)


def build_graph(obs: list[FrameObservation], object_points: np.ndarray, camera: CameraIntrinsics, sigma_px: float,
                opts: RefineOptions, robust: bool = True) -> gtsam.NonlinearFactorGraph:
    graph = gtsam.NonlinearFactorGraph()
    base = gtsam.noiseModel.Isotropic.Sigma(2, sigma_px)
    noise = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(opts.huber_k), base) \
        if robust else base
    use_dq = opts.joint_noise_rad > 0
    for i, o in enumerate(obs):
        keys = [KEY_X, KEY_Y] + ([KEY_K] if opts.refine_intrinsics else []) + ([_key_dq(i)] if use_dq else [])
        J = o.chain_jacobian if use_dq else None
        if use_dq:
            if J is None:
                raise ValueError("joint noise needs each frame's flange Jacobian")
            graph.add(gtsam.PriorFactorVector(_key_dq(i), np.zeros(J.shape[1]),
                                              gtsam.noiseModel.Isotropic.Sigma(J.shape[1], opts.joint_noise_rad)))
        A = o.T_chain
        for cid, uv in zip(o.ids, o.uv_px):
            graph.add(_corner_factor(noise, keys, A, object_points[cid:cid + 1], uv, camera,
                                     opts.refine_intrinsics, J))
    return graph


def _values(X: np.ndarray, Y: np.ndarray, camera: CameraIntrinsics, obs: list[FrameObservation],
            opts: RefineOptions, joint_errors: dict[int, np.ndarray] | None = None) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(KEY_X, gtsam.Pose3(X))
    v.insert(KEY_Y, gtsam.Pose3(Y))
    if opts.refine_intrinsics:
        v.insert(KEY_K, np.array([camera.fx, camera.fy, camera.cx, camera.cy]))
    if opts.joint_noise_rad > 0:
        for i, o in enumerate(obs):
            v.insert(_key_dq(i), (joint_errors or {}).get(o.frame, np.zeros(o.flange_jacobian.shape[1])))
    return v


@dataclass
class _Solution:
    X: np.ndarray
    Y: np.ndarray
    camera: CameraIntrinsics
    joint_errors: dict[int, np.ndarray]
    cost: float
    iterations: int
    values: gtsam.Values
    graph: gtsam.NonlinearFactorGraph


def _unpack(values: gtsam.Values, obs, camera, opts) -> tuple[np.ndarray, np.ndarray, CameraIntrinsics, dict]:
    X = values.atPose3(KEY_X).matrix()
    Y = values.atPose3(KEY_Y).matrix()
    cam = with_intrinsics(camera, values.atVector(KEY_K)) if opts.refine_intrinsics else camera
    dq = {o.frame: values.atVector(_key_dq(i)) for i, o in enumerate(obs)} if opts.joint_noise_rad > 0 else {}
    return X, Y, cam, dq


def _optimize(graph, initial: gtsam.Values, obs, camera, opts) -> _Solution:
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(opts.max_iterations)
    params.setRelativeErrorTol(1e-9)
    params.setAbsoluteErrorTol(1e-14)
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    values = optimizer.optimize()
    X, Y, cam, dq = _unpack(values, obs, camera, opts)
    return _Solution(X, Y, cam, dq, graph.error(values), optimizer.iterations(), values, graph)


def _huber_weights(e: np.ndarray, k: float) -> np.ndarray:
    """IRLS weights of the Huber loss for whitened 2D residual norms ``e``."""
    return np.where(e <= k, 1.0, k / np.maximum(e, 1e-300))


def _robust_cost(obs, object_points, X, Y, camera, sigma_px, k) -> float:
    cost = 0.0
    for o in obs:
        m = corner_model(X, o.T_chain, Y, object_points[o.ids], camera, jacobians=False)
        e = np.linalg.norm(np.where(m["valid"][:, None], m["uv"] - o.uv_px, 1e3), axis=1) / sigma_px
        cost += float(np.sum(np.where(e <= k, 0.5 * e ** 2, k * e - 0.5 * k ** 2)))
    return cost


def polish(obs, object_points, camera, start: HandEye, sigma_px: float, k: float, iterations: int = 15
           ) -> tuple[HandEye, float]:
    """A few vectorised Levenberg-Marquardt steps (Huber IRLS) on X, Y from a closed-form start: cheap
    screening of the starts, so gtsam's solve runs once from the best basin.

    Kept beside gtsam on purpose (docs/benchmarks.md, "Answered investigations"): ranking the raw starts
    instead sends gtsam into a wrong minimum (1.6-2.5 m off) on 4 of 56 few-pose captures where this finds the
    right one, and running gtsam from every start instead gives the same results at about 5.7x the time (1.59
    vs 0.28 s each)."""
    X, Y = start.X.copy(), start.Y.copy()
    cost = _robust_cost(obs, object_points, X, Y, camera, sigma_px, k)
    lam = 1e-3
    for _ in range(iterations):
        H, g = np.zeros((12, 12)), np.zeros(12)
        for o in obs:
            m = corner_model(X, o.T_chain, Y, object_points[o.ids], camera)
            v = m["valid"]
            r = (m["uv"] - o.uv_px)[v] / sigma_px
            J = np.concatenate([m["J_X"], m["J_Y"]], axis=2)[v] / sigma_px
            w = _huber_weights(np.linalg.norm(r, axis=1), k)
            H += np.einsum("n,nai,naj->ij", w, J, J)
            g += np.einsum("n,nai,na->i", w, J, r)
        improved = False
        for _ in range(8):
            try:
                d = -np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-12), g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            X1 = X @ gtsam.Pose3.Expmap(d[:6]).matrix()
            Y1 = Y @ gtsam.Pose3.Expmap(d[6:]).matrix()
            c1 = _robust_cost(obs, object_points, X1, Y1, camera, sigma_px, k)
            if c1 < cost:
                X, Y, lam, improved = X1, Y1, max(lam / 10, 1e-9), True
                rel = (cost - c1) / max(cost, 1e-300)
                cost = c1
                break
            lam *= 10
        if not improved or rel < 1e-10:
            break
    return HandEye(X, Y), cost


def _solve(obs, object_points, camera, starts: dict[str, HandEye], sigma_px, opts
           ) -> tuple[_Solution, str, dict[str, float]]:
    costs, polished = {}, {}
    for name in sorted(starts):
        polished[name], costs[name] = polish(obs, object_points, camera, starts[name], sigma_px, opts.huber_k)
    order = sorted(costs, key=lambda n: (round(costs[n], 9), n))[:max(opts.n_starts, 1)]
    graph = build_graph(obs, object_points, camera, sigma_px, opts)
    best, best_name = None, ""
    for name in order:
        s = polished[name]
        sol = _optimize(graph, _values(s.X, s.Y, camera, obs, opts), obs, camera, opts)
        if best is None or sol.cost < best.cost - 1e-9 * max(abs(best.cost), 1.0):
            best, best_name = sol, name
    return best, best_name, costs


def _resolve(obs, object_points, sol: _Solution, camera, sigma_px, opts) -> _Solution:
    """Re-solve from a previous solution (after rejecting frames or changing sigma)."""
    graph = build_graph(obs, object_points, camera, sigma_px, opts)
    return _optimize(graph, _values(sol.X, sol.Y, sol.camera, obs, opts, sol.joint_errors), obs, camera, opts)


def _robust_sigma(residuals: dict[int, np.ndarray]) -> float:
    r = np.concatenate([v.reshape(-1) for v in residuals.values()])
    return float(1.4826 * np.median(np.abs(r)))


def _sigma_estimate(residuals: dict[int, np.ndarray], n_params: int) -> float:
    r = np.concatenate([v.reshape(-1) for v in residuals.values()])
    return float(np.sqrt(np.sum(r ** 2) / max(len(r) - n_params, 1)))


def refine(obs: list[FrameObservation], object_points: np.ndarray, camera: CameraIntrinsics,
           starts: dict[str, HandEye], opts: RefineOptions = RefineOptions()) -> RefineResult:
    """Refine from the closed-form ``starts``; reject outlier frames; covariance from Marginals.

    Frames are used in the order given (``used`` and ``frame_rms_px`` follow it): calibrate.py passes them in
    its canonical joint order, which sorting by frame number here would undo."""
    if not starts:
        raise RefineError("no closed-form start (every OpenCV method failed)")
    if len({o.mount for o in obs}) > 1:
        raise ValueError("the observations mix mounts (eye-to-hand and eye-in-hand)")
    obs = list(obs)
    n_params = 12 + (4 if opts.refine_intrinsics else 0)
    sol, start_name, start_costs = _solve(obs, object_points, camera, starts, opts.sigma_px, opts)
    sigma = opts.sigma_px
    rejected: list[tuple[int, str]] = []
    max_reject = int(np.floor(opts.max_outlier_fraction * len(obs)))
    while opts.reject_outliers and len(rejected) < max_reject and len(obs) > 3:
        res = frame_residuals(obs, object_points, sol.X, sol.Y, sol.camera, sol.joint_errors)
        s = max(_robust_sigma(res), 1e-3)
        worst, worst_ratio = None, 1.0
        for o in obs:
            r = res[o.frame]
            stat = float(np.sum(r ** 2)) / s ** 2
            limit = chi2.isf(opts.outlier_probability, 2 * len(r))
            rms = float(np.sqrt(np.mean(np.sum(r ** 2, axis=1))))
            if stat > limit and rms > opts.min_outlier_px and stat / limit > worst_ratio:
                worst, worst_ratio, worst_rms = o, stat / limit, rms
        if worst is None:
            break
        rejected.append((worst.frame, f"outlier: reprojection RMS {worst_rms:.2f} px "
                                      f"(corner noise {s:.2f} px)"))
        obs = [o for o in obs if o is not worst]
        sol = _resolve(obs, object_points, sol, camera, max(s, 1e-3), opts)
        sigma = max(s, 1e-3)
    # final solve with the corner sigma the residuals show, then the covariance
    res = frame_residuals(obs, object_points, sol.X, sol.Y, sol.camera, sol.joint_errors)
    sigma = max(_sigma_estimate(res, n_params), 1e-3)
    sol = _resolve(obs, object_points, sol, camera, sigma, opts)
    if sol.iterations >= opts.max_iterations:
        raise RefineError(f"the refinement did not converge in {opts.max_iterations} iterations")
    res = frame_residuals(obs, object_points, sol.X, sol.Y, sol.camera, sol.joint_errors)
    sigma = max(_sigma_estimate(res, n_params), 1e-3)
    cov, cov_err = None, ""
    try:
        gauss = build_graph(obs, object_points, camera, sigma, opts, robust=False)
        marg = gtsam.Marginals(gauss, sol.values)
        keys = [KEY_X, KEY_Y] + ([KEY_K] if opts.refine_intrinsics else [])
        cov = marg.jointMarginalCovariance(gtsam.KeyVector(keys)).fullMatrix()
        if not np.all(np.isfinite(cov)):
            cov, cov_err = None, "covariance is not finite"
    except RuntimeError as exc:
        cov_err = "singular information matrix" if "ndetermin" in str(exc) or not str(exc).strip() \
            else str(exc).strip().splitlines()[0]
    frame_rms = {f: float(np.sqrt(np.mean(np.sum(r ** 2, axis=1)))) for f, r in res.items()}
    all_r = np.concatenate([r for r in res.values()])
    return RefineResult(sol.X, sol.Y, sol.camera, cov, sigma, float(np.sqrt(np.mean(np.sum(all_r ** 2, axis=1)))),
                        frame_rms, [o.frame for o in obs], rejected, start_name, start_costs, sol.iterations,
                        sol.joint_errors, cov_err)
