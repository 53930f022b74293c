"""Markerless calibration check: the rendered robot surface aligned to the measured depth (open3d ICP).

For a few frames of an RGB-D session, the robot is rendered at its joint readings through the calibrated
camera (labeler.render.RobotRenderer); its depth pixels become the source cloud, the measured depth around
the robot the target. Point-to-plane ICP (open3d, which lives behind this module) gives per frame a
correction ``T_fix`` in the camera frame (measured = T_fix @ rendered); the frames are combined by their
ICP information matrices (directions one view leaves free, e.g. along a link's axis, get no weight), and
``T_camera_base_refined = T_fix @ T_camera_base``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera import undistorted_rays
from ..errors import InputError
from ..kinematics import RobotModel
from ..session import load_session, read_depth
from ..transforms import invert, make_transform, matrix_from_rotvec, pose_error, rotvec_from_matrix


@dataclass
class DepthCheckResult:
    """How far the depth says the calibration is off, and the corrected transform."""

    T_camera_base_refined: np.ndarray
    offset_mm: float                  # base origin shift in the camera frame
    offset_camera_mm: list[float]
    rotation_deg: float
    surface_shift_mm: float           # mean displacement of the robot's surface points
    rms_before_mm: float              # point-to-plane residual of the inliers, before and after
    rms_after_mm: float
    frames: list[int]
    spread_mm: float                  # RMS of per-frame corrections around the combined one
    spread_deg: float


def _cloud(depth_m: np.ndarray, rays: np.ndarray, mask: np.ndarray, stride: int = 2) -> np.ndarray:
    sel = np.zeros_like(mask)
    sel[::stride, ::stride] = True
    sel &= mask & (depth_m > 0)
    z = depth_m[sel].astype(float)
    xy = rays[sel]
    return np.column_stack([xy[:, 0] * z, xy[:, 1] * z, z])


def _target_mask(rendered_m: np.ndarray, measured_m: np.ndarray, grow_px: int, margin_m: float) -> np.ndarray:
    """Measured pixels near the rendered robot in the image and in depth."""
    robot = rendered_m > 0
    kernel = np.ones((2 * grow_px + 1, 2 * grow_px + 1), np.uint8)
    near = cv2.dilate(robot.astype(np.uint8), kernel) > 0
    far = cv2.dilate(rendered_m.astype(np.float32), kernel)
    close = -cv2.dilate(np.where(robot, -rendered_m, -1e3).astype(np.float32), kernel)
    return near & (measured_m > 0) & (measured_m < far + margin_m) & (measured_m > close - margin_m)


def check_calibration(session_path: str | Path, T_camera_base: np.ndarray, frames: int = 5,
                      max_distance_m: float = 0.03, progress=None) -> DepthCheckResult:
    """Align the rendered robot to the measured depth over ``frames`` frames spread over the session."""
    import open3d as o3d

    from ..render import RobotRenderer

    probe = load_session(session_path)
    model = RobotModel(probe.robot)
    session = load_session(session_path, robot_override=probe.robot, lower_limits=model.lower_limits,
                           upper_limits=model.upper_limits)
    if not session.frames:
        raise InputError("no usable frames", path=session_path)
    picks = sorted({int(round(i)) for i in np.linspace(0, len(session.frames) - 1, min(frames, len(session.frames)))})
    rays = undistorted_rays(session.camera)
    renderer = RobotRenderer(model, session.camera, mesh_set="visual")
    reg = o3d.pipelines.registration
    fixes, infos, used, sources, targets = [], [], [], [], []
    try:
        for n, k in enumerate(picks):
            frame = session.frames[k]
            rendered, mask = renderer.render(T_camera_base, model.fk(frame.q).T_base_geometries)
            measured = read_depth(frame.depth, session.camera, session.depth_unit_m, frame.index)
            src = _cloud(rendered, rays, mask)
            tgt = _cloud(measured, rays, _target_mask(rendered, measured, 12, 3 * max_distance_m), stride=1)
            if progress:
                progress(n + 1, len(picks))
            if len(src) < 200 or len(tgt) < 200:
                continue
            source = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(src))
            target = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(tgt))
            target.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(20))
            target.orient_normals_towards_camera_location(np.zeros(3))
            sources.append(source)
            targets.append(target)
            used.append(frame.index)
    finally:
        renderer.close()
    if not used:
        raise InputError("the rendered robot and the measured depth do not overlap in any checked frame "
                         "(robot out of view, no depth, or the calibration is far off)", path=session_path)
    T_fix = np.eye(4)
    for round_max in (2 * max_distance_m, max_distance_m):   # coarse then fine correspondences
        fixes, infos = [], []
        for source, target in zip(sources, targets):
            res = reg.registration_icp(source, target, round_max, T_fix, reg.TransformationEstimationPointToPlane(),
                                       reg.ICPConvergenceCriteria(max_iteration=60))
            fixes.append(res.transformation)
            infos.append(reg.get_information_matrix_from_point_clouds(source, target, round_max, res.transformation))
        T_fix = _combine(fixes, infos, T_fix)
    before = [_residual_mm(s, t, np.eye(4), max_distance_m) for s, t in zip(sources, targets)]
    after = [_residual_mm(s, t, T_fix, max_distance_m) for s, t in zip(sources, targets)]
    T_new = T_fix @ T_camera_base
    dt, dr = pose_error(T_new, T_camera_base)
    pts = np.vstack([np.asarray(s.points) for s in sources])
    shift = float(np.mean(np.linalg.norm(pts @ T_fix[:3, :3].T + T_fix[:3, 3] - pts, axis=1)))
    dev = [pose_error(F, T_fix) for F in fixes]
    return DepthCheckResult(T_new, dt * 1000, ((T_new[:3, 3] - T_camera_base[:3, 3]) * 1000).tolist(),
                            float(np.degrees(dr)), shift * 1000, float(np.mean(before)), float(np.mean(after)), used,
                            float(np.sqrt(np.mean([d[0] ** 2 for d in dev]))) * 1000,
                            float(np.degrees(np.sqrt(np.mean([d[1] ** 2 for d in dev])))))


def _combine(fixes: list[np.ndarray], infos: list[np.ndarray], T_ref: np.ndarray) -> np.ndarray:
    """Information-weighted mean of per-frame corrections, in open3d's tangent [rot, trans] around T_ref."""
    total, rhs = np.zeros((6, 6)), np.zeros(6)
    for F, info in zip(fixes, infos):
        d = F @ invert(T_ref)
        xi = np.concatenate([rotvec_from_matrix(d[:3, :3]), d[:3, 3]])
        total += info
        rhs += info @ xi
    xi = np.linalg.lstsq(total, rhs, rcond=1e-9)[0]
    return make_transform(matrix_from_rotvec(xi[:3]), xi[3:]) @ T_ref


def _residual_mm(source, target, T: np.ndarray, max_distance_m: float) -> float:
    import open3d as o3d

    ev = o3d.pipelines.registration.evaluate_registration(source, target, max_distance_m, T)
    return float(ev.inlier_rmse * 1000)
