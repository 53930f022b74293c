"""The two hand-eye mounts as one model: per frame i, ``T_camera_target_i = X @ A_i @ Y``.

| mount | camera | target | X (unknown) | A_i (known) | Y (unknown) |
|---|---|---|---|---|---|
| ``eye_to_hand`` | fixed | on the flange | ``T_camera_base`` | ``T_base_flange_i`` | ``T_flange_marker`` |
| ``eye_in_hand`` | on the flange | fixed | ``T_camera_flange`` | ``T_flange_base_i`` | ``T_base_target`` |

(``T_camera_flange = inv(T_flange_camera)``.)

The closed forms, the refinement, the covariance and the verdict work on X, A_i and Y alone; only this module
knows which robot frames they are. Tangents are gtsam's Pose3 ones: [rotation, translation], body frame.
"""

from __future__ import annotations

import numpy as np

from ..transforms import invert

EYE_TO_HAND = "eye_to_hand"
EYE_IN_HAND = "eye_in_hand"
MOUNTS = (EYE_TO_HAND, EYE_IN_HAND)


def check_mount(mount: str) -> str:
    """``mount`` if it is one of MOUNTS; ValueError otherwise."""
    if mount not in MOUNTS:
        raise ValueError(f"mount must be one of {', '.join(MOUNTS)}, got '{mount}'")
    return mount


def chain_pose(mount: str, T_base_flange: np.ndarray) -> np.ndarray:
    """A_i, the known pose between the two unknowns, from the frame's flange pose."""
    return np.asarray(T_base_flange, float) if check_mount(mount) == EYE_TO_HAND else invert(T_base_flange)


def adjoint(T: np.ndarray) -> np.ndarray:
    """(6, 6) adjoint of a pose in [rot, trans] order: ``T @ Exp(xi) @ inv(T) = Exp(adjoint(T) @ xi)``."""
    R, t = T[:3, :3], T[:3, 3]
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return np.block([[R, np.zeros((3, 3))], [tx @ R, R]])


def chain_jacobian(mount: str, T_base_flange: np.ndarray, J_flange: np.ndarray) -> np.ndarray:
    """Body-tangent derivative of A_i w.r.t. d, given that of the flange pose, ``T_base_flange @ Exp(J d)``.

    Eye-in-hand: ``inv(T_base_flange @ Exp(J d)) = Exp(-J d) @ A_i = A_i @ Exp(-adjoint(T_base_flange) @ J d)``."""
    if check_mount(mount) == EYE_TO_HAND:
        return J_flange
    return -adjoint(np.asarray(T_base_flange, float)) @ J_flange


def unknowns(mount: str, X: np.ndarray, Y: np.ndarray) -> dict[str, np.ndarray]:
    """The result's transforms by their names in calibration.json."""
    if check_mount(mount) == EYE_TO_HAND:
        return {"T_camera_base": X, "T_flange_marker": Y}
    return {"T_flange_camera": invert(X), "T_base_target": Y}


def from_unknowns(mount: str, transforms: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
    """X, Y from the named transforms (the inverse of ``unknowns``)."""
    if check_mount(mount) == EYE_TO_HAND:
        return transforms["T_camera_base"], transforms["T_flange_marker"]
    return invert(transforms["T_flange_camera"]), transforms["T_base_target"]


def camera_base(mount: str, X: np.ndarray, T_base_flange: np.ndarray) -> np.ndarray:
    """The frame's ``T_camera_base``: X for a fixed camera, ``inv(T_base_flange @ T_flange_camera)`` on the hand."""
    return X if check_mount(mount) == EYE_TO_HAND else X @ invert(T_base_flange)


def readable_jacobian(mount: str, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(12, 12) map from the [X, Y] body tangents to the readable errors of calibration.json's std fields.

    Eye-to-hand: ``T_camera_base`` in camera axes (rotation as a left perturbation, the base origin's shift in
    the camera frame), ``T_flange_marker`` in flange axes. Eye-in-hand: ``T_flange_camera`` in flange axes (the
    camera origin's shift on the flange; with ``X' = X @ Exp([w, v])``, ``inv(X') = Exp(-[w, v]) @ inv(X)``: the
    rotation -w, the shift ``t x w - v``), ``T_base_target`` in base axes."""
    D = np.zeros((12, 12))
    RY = Y[:3, :3]
    D[6:9, 6:9] = D[9:12, 9:12] = RY
    if check_mount(mount) == EYE_TO_HAND:
        D[0:3, 0:3] = D[3:6, 3:6] = X[:3, :3]
    else:
        t = invert(X)[:3, 3]
        D[0:3, 0:3] = D[3:6, 3:6] = -np.eye(3)
        D[3:6, 0:3] = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return D
