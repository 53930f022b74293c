"""Closed-form hand-eye starts from OpenCV, with its argument conventions converted here, once.

Both mounts in mount.py's form: ``T_camera_target_i = X @ A_i @ Y`` for every frame i (eye-to-hand: X =
``T_camera_base``, A_i = ``T_base_flange_i``, Y = ``T_flange_marker``; eye-in-hand: X = ``T_camera_flange``,
A_i = ``T_flange_base_i``, Y = ``T_base_target``). In those terms OpenCV's conventions read the same for both:

- ``cv2.calibrateHandEye(R_gripper2base, t_gripper2base, R_target2cam, t_target2cam)``: pass ``inv(A_i)``
  as "gripper2base" and the PnP pose ``T_camera_target`` as "target2cam"; its "cam2gripper" result is
  ``inv(X)``. Eye-in-hand, as OpenCV writes it, that is the FK pose ``T_base_flange`` in and ``T_flange_camera``
  out; eye-to-hand the inverse FK pose ``T_flange_base`` in and ``T_base_camera`` out. Y follows per frame
  and is averaged.
- ``cv2.calibrateRobotWorldHandEye`` solves A X = Z B with A = "world2cam", B = "base2gripper": with
  world2cam = ``T_camera_target`` and base2gripper = A_i (no inversion) its "base2world" is ``inv(Y)``
  and its "gripper2cam" is X (eye-to-hand: ``T_marker_flange`` and ``T_camera_base``; eye-in-hand:
  ``T_target_base`` and ``T_camera_flange``).
Both are checked against synthetic truth for both mounts in tests/labeler/calibration/test_handeye.py.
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
    """One estimate of both unknowns, X and Y of mount.py (eye-to-hand: T_camera_base, T_flange_marker;
    eye-in-hand: T_camera_flange, T_base_target)."""

    X: np.ndarray
    Y: np.ndarray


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


def y_from(X: np.ndarray, T_chains: np.ndarray, T_camera_markers: np.ndarray) -> np.ndarray:
    """Y (``T_flange_marker`` or ``T_base_target``) averaged over frames, given X."""
    Ts = np.array([invert(A) @ invert(X) @ Tcm for A, Tcm in zip(T_chains, T_camera_markers)])
    # rotation: the chordal L2 mean (the summed matrices projected onto SO(3))
    return make_transform(nearest_rotation(np.sum(Ts[:, :3, :3], axis=0)), Ts[:, :3, 3].mean(axis=0))


def solve_closed_form(method: str, T_chains: np.ndarray, T_camera_markers: np.ndarray) -> HandEye:
    """One OpenCV solution from the chain poses A_i (mount.chain_pose) and the PnP target poses; ValueError
    if the method is unknown or OpenCV fails."""
    A = np.asarray(T_chains, dtype=float)
    T_cm = np.asarray(T_camera_markers, dtype=float)
    try:
        if method in HAND_EYE_METHODS:
            A_inv = np.array([invert(T) for T in A])
            R, t = cv2.calibrateHandEye([T[:3, :3] for T in A_inv], [T[:3, 3].reshape(3, 1) for T in A_inv],
                                        [T[:3, :3] for T in T_cm], [T[:3, 3].reshape(3, 1) for T in T_cm],
                                        method=HAND_EYE_METHODS[method])
            X = invert(make_transform(R, t.reshape(3)))
            Y = y_from(X, A, T_cm)
        elif method in ROBOT_WORLD_METHODS:
            R_yi, t_yi, R_x, t_x = cv2.calibrateRobotWorldHandEye(
                [T[:3, :3] for T in T_cm], [T[:3, 3].reshape(3, 1) for T in T_cm],
                [T[:3, :3] for T in A], [T[:3, 3].reshape(3, 1) for T in A],
                method=ROBOT_WORLD_METHODS[method])
            X = make_transform(R_x, t_x.reshape(3))
            Y = invert(make_transform(R_yi, t_yi.reshape(3)))
        else:
            raise ValueError(f"unknown hand-eye method '{method}'; valid: {', '.join(METHODS)}")
    except cv2.error as exc:
        raise ValueError(f"OpenCV {method} failed: {str(exc).strip().splitlines()[-1]}") from None
    if not (np.all(np.isfinite(X)) and np.all(np.isfinite(Y))):
        raise ValueError(f"OpenCV {method} returned a non-finite result")
    # re-orthonormalise (some methods return slightly non-orthogonal rotations)
    return HandEye(*(make_transform(nearest_rotation(T[:3, :3]), T[:3, 3]) for T in (X, Y)))


def closed_form_starts(T_chains: np.ndarray, T_camera_markers: np.ndarray,
                       methods: tuple[str, ...] = METHODS) -> tuple[dict[str, HandEye], dict[str, str]]:
    """Every OpenCV method's result from the chain poses A_i and PnP poses; second dict: methods that failed
    and why."""
    out, failed = {}, {}
    for m in methods:
        try:
            out[m] = solve_closed_form(m, T_chains, T_camera_markers)
        except ValueError as exc:
            failed[m] = str(exc)
    return out, failed
