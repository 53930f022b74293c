"""Rigid transforms as 4x4 numpy arrays.

``T_a_b`` maps points in frame b to frame a: ``p_a = T_a_b @ p_b``.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def make_transform(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """4x4 transform from a 3x3 rotation and a translation (m)."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.asarray(t, dtype=float).reshape(3)
    return T


def invert(T_a_b: np.ndarray) -> np.ndarray:
    """``T_b_a`` from ``T_a_b`` (exact rigid inverse)."""
    R = T_a_b[:3, :3]
    t = T_a_b[:3, 3]
    return make_transform(R.T, -R.T @ t)


def transform_points(T_a_b: np.ndarray, points_b: np.ndarray) -> np.ndarray:
    """Apply ``T_a_b`` to an (N, 3) array of points in frame b; returns (N, 3) points in frame a."""
    points_b = np.asarray(points_b, dtype=float).reshape(-1, 3)
    return points_b @ T_a_b[:3, :3].T + T_a_b[:3, 3]


def rigid_transform(points_a: np.ndarray, points_b: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """``T_a_b`` minimising sum_i w_i |a_i - T_a_b b_i|^2 (weighted Kabsch, no scale) over (N, 3) point pairs,
    N >= 3; collinear points leave the rotation about their line arbitrary (scipy's warning silenced)."""
    import warnings

    a, b = np.asarray(points_a, float).reshape(-1, 3), np.asarray(points_b, float).reshape(-1, 3)
    w = np.ones(len(a)) if weights is None else np.asarray(weights, float).reshape(-1)
    ca, cb = np.average(a, axis=0, weights=w), np.average(b, axis=0, weights=w)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        R = Rotation.align_vectors(a - ca, b - cb, weights=w)[0].as_matrix()
    return make_transform(R, ca - R @ cb)


def matrix_from_rotvec(rotvec: np.ndarray) -> np.ndarray:
    """3x3 rotation matrix from an axis-angle vector (rad)."""
    return Rotation.from_rotvec(np.asarray(rotvec, dtype=float)).as_matrix()


def rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    """Axis-angle vector (rad) from a 3x3 rotation matrix."""
    return Rotation.from_matrix(R).as_rotvec()


def nearest_rotation(M: np.ndarray) -> np.ndarray:
    """The rotation closest to a 3x3 matrix in Frobenius norm: ``U @ diag(1, 1, det(U Vt)) @ Vt`` from the SVD
    ``M = U S Vt`` (the sign fix keeps det +1 instead of returning a reflection).

    Re-orthonormalises a nearly-orthogonal rotation, and projects a sum of rotations onto SO(3) (their
    chordal L2 mean)."""
    U, _, Vt = np.linalg.svd(np.asarray(M, dtype=float))
    return U @ np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))]) @ Vt


def matrix_from_rpy(rpy: np.ndarray) -> np.ndarray:
    """3x3 rotation from URDF roll-pitch-yaw (fixed axes x, y, z): ``Rz(yaw) @ Ry(pitch) @ Rx(roll)``."""
    return Rotation.from_euler("xyz", np.asarray(rpy, dtype=float)).as_matrix()


def look_at(eye_m: np.ndarray, target_m: np.ndarray, up: np.ndarray = (0.0, 0.0, 1.0)) -> np.ndarray:
    """``T_world_camera`` for an OpenCV camera (z forward, y down) at ``eye_m`` looking at ``target_m``."""
    eye = np.asarray(eye_m, dtype=float)
    z = np.asarray(target_m, dtype=float) - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, np.asarray(up, dtype=float))
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to the up vector")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.column_stack([x, y, z]), eye)


def pose_error(T_est: np.ndarray, T_true: np.ndarray) -> tuple[float, float]:
    """Translation error (m) and rotation error (rad) between two transforms of the same frames."""
    dT = invert(T_true) @ T_est
    angle = float(np.linalg.norm(rotvec_from_matrix(dT[:3, :3])))
    return float(np.linalg.norm(T_est[:3, 3] - T_true[:3, 3])), angle


def as_matrix(value: object, name: str = "transform") -> np.ndarray:
    """Validate a 4x4 row-major list (JSON) as a rigid transform; raise ValueError otherwise."""
    try:
        T = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} is not a 4x4 matrix of numbers") from None
    if T.shape != (4, 4):
        raise ValueError(f"{name} has shape {T.shape}, expected (4, 4)")
    if not np.all(np.isfinite(T)):
        raise ValueError(f"{name} contains NaN or infinite values")
    R = T[:3, :3]
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6) or not np.allclose(R @ R.T, np.eye(3), atol=1e-4) \
            or np.linalg.det(R) < 0:
        raise ValueError(f"{name} is not a rigid transform (rotation not orthonormal or last row not 0 0 0 1)")
    return T
