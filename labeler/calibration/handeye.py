"""Closed-form eye-to-hand starts from OpenCV, with its argument conventions converted here, once.

Eye-to-hand (camera fixed, marker on the flange): ``T_camera_marker_i = T_camera_base @ T_base_flange_i @
T_flange_marker`` for every frame i.

- ``cv2.calibrateHandEye`` is written for eye-in-hand; for eye-to-hand pass the inverse FK pose
  (``T_flange_base``, its "gripper2base" slot) and the PnP pose ``T_camera_marker`` ("target2cam"); its
  "cam2gripper" result is then ``T_base_camera``. ``T_flange_marker`` follows per frame and is averaged.
- ``cv2.calibrateRobotWorldHandEye`` solves A X = Z B with A = "world2cam", B = "base2gripper": with
  world2cam = ``T_camera_marker`` and base2gripper = ``T_base_flange`` (no inversion) its "base2world"
  is ``T_marker_flange`` and its "gripper2cam" is ``T_camera_base``.
Both are checked against synthetic truth in tests/labeler/calibration/test_handeye.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from ..camera import CameraIntrinsics
from ..transforms import invert, make_transform, nearest_rotation
from .targets import MarkerSpec

HAND_EYE_METHODS = {"tsai": cv2.CALIB_HAND_EYE_TSAI, "park": cv2.CALIB_HAND_EYE_PARK,
                    "horaud": cv2.CALIB_HAND_EYE_HORAUD, "andreff": cv2.CALIB_HAND_EYE_ANDREFF,
                    "daniilidis": cv2.CALIB_HAND_EYE_DANIILIDIS}
ROBOT_WORLD_METHODS = {"shah": cv2.CALIB_ROBOT_WORLD_HAND_EYE_SHAH, "li": cv2.CALIB_ROBOT_WORLD_HAND_EYE_LI}
METHODS = tuple(HAND_EYE_METHODS) + tuple(ROBOT_WORLD_METHODS)


@dataclass(frozen=True)
class HandEye:
    """One estimate of both unknowns of eye-to-hand calibration."""

    T_camera_base: np.ndarray
    T_flange_marker: np.ndarray


def pnp_pose(spec: MarkerSpec, ids: np.ndarray, uv_px: np.ndarray, camera: CameraIntrinsics) -> np.ndarray | None:
    """``T_camera_marker`` from one frame's corners (IPPE: the lower-error of the two planar solutions)."""
    obj = spec.object_points()[ids].reshape(-1, 1, 3)
    img = np.asarray(uv_px, dtype=float).reshape(-1, 1, 2)
    flag = cv2.SOLVEPNP_IPPE_SQUARE if spec.kind == "aruco" else cv2.SOLVEPNP_IPPE
    try:
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, img, camera.K, camera.dist, flags=flag)
    except cv2.error:
        return None
    if n == 0:
        return None
    best = int(np.argmin(np.asarray(errs).reshape(-1)))
    R, _ = cv2.Rodrigues(rvecs[best])
    T = make_transform(R, tvecs[best].reshape(3))
    return T if T[2, 3] > 0 else None


def flange_marker_from(T_camera_base: np.ndarray, T_base_flanges: np.ndarray, T_camera_markers: np.ndarray
                       ) -> np.ndarray:
    """``T_flange_marker`` averaged over frames, given ``T_camera_base``."""
    Ts = np.array([invert(Tbf) @ invert(T_camera_base) @ Tcm for Tbf, Tcm in zip(T_base_flanges, T_camera_markers)])
    # rotation: the chordal L2 mean (the summed matrices projected onto SO(3))
    return make_transform(nearest_rotation(np.sum(Ts[:, :3, :3], axis=0)), Ts[:, :3, 3].mean(axis=0))


def solve_closed_form(method: str, T_base_flanges: np.ndarray, T_camera_markers: np.ndarray) -> HandEye:
    """One OpenCV eye-to-hand solution; ValueError if the method is unknown or OpenCV fails."""
    T_bf = np.asarray(T_base_flanges, dtype=float)
    T_cm = np.asarray(T_camera_markers, dtype=float)
    try:
        if method in HAND_EYE_METHODS:
            T_fb = np.array([invert(T) for T in T_bf])
            R, t = cv2.calibrateHandEye([T[:3, :3] for T in T_fb], [T[:3, 3].reshape(3, 1) for T in T_fb],
                                        [T[:3, :3] for T in T_cm], [T[:3, 3].reshape(3, 1) for T in T_cm],
                                        method=HAND_EYE_METHODS[method])
            T_camera_base = invert(make_transform(R, t.reshape(3)))
            T_flange_marker = flange_marker_from(T_camera_base, T_bf, T_cm)
        elif method in ROBOT_WORLD_METHODS:
            R_mf, t_mf, R_cb, t_cb = cv2.calibrateRobotWorldHandEye(
                [T[:3, :3] for T in T_cm], [T[:3, 3].reshape(3, 1) for T in T_cm],
                [T[:3, :3] for T in T_bf], [T[:3, 3].reshape(3, 1) for T in T_bf],
                method=ROBOT_WORLD_METHODS[method])
            T_camera_base = make_transform(R_cb, t_cb.reshape(3))
            T_flange_marker = invert(make_transform(R_mf, t_mf.reshape(3)))
        else:
            raise ValueError(f"unknown hand-eye method '{method}'; valid: {', '.join(METHODS)}")
    except cv2.error as exc:
        raise ValueError(f"OpenCV {method} failed: {str(exc).strip().splitlines()[-1]}") from None
    if not (np.all(np.isfinite(T_camera_base)) and np.all(np.isfinite(T_flange_marker))):
        raise ValueError(f"OpenCV {method} returned a non-finite result")
    # re-orthonormalise (some methods return slightly non-orthogonal rotations)
    return HandEye(*(make_transform(nearest_rotation(T[:3, :3]), T[:3, 3]) for T in (T_camera_base, T_flange_marker)))


def closed_form_starts(T_base_flanges: np.ndarray, T_camera_markers: np.ndarray,
                       methods: tuple[str, ...] = METHODS) -> tuple[dict[str, HandEye], dict[str, str]]:
    """Every OpenCV method's result; second dict: methods that failed and why."""
    out, failed = {}, {}
    for m in methods:
        try:
            out[m] = solve_closed_form(m, T_base_flanges, T_camera_markers)
        except ValueError as exc:
            failed[m] = str(exc)
    return out, failed
