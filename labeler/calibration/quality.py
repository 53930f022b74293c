"""Judging a calibration: standard deviations in readable frames, the verdict, pose advice, overlays.

The covariance from refine.py is over the body tangents [rot, trans] of X and Y (mount.py). Here it is mapped
into readable frames (mount.readable_jacobian): eye-to-hand ``T_camera_base`` in camera axes (rotation as a
left perturbation, translation of the base origin in the camera frame) and ``T_flange_marker`` in flange
axes; eye-in-hand ``T_flange_camera`` in flange axes (the camera origin on the flange) and ``T_base_target`` in
base axes. The verdict compares the camera pose's standard deviations (``T_camera_base`` or
``T_flange_camera``, what labelling needs) with targets (mm, deg); "needs more poses" comes with the number and
kind of poses that would meet them, predicted from the information matrix (the same Fisher information the
refinement's covariance is the inverse of).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import CameraIntrinsics
from ..transforms import (
    invert,
    make_transform,
    matrix_from_rotvec,
    nearest_rotation,
    rotvec_from_matrix,
    transform_points,
)
from .mount import EYE_IN_HAND, EYE_TO_HAND, chain_pose, check_mount, readable_jacobian
from .refine import information_matrix


@dataclass(frozen=True)
class MountWords:
    """How the verdict names a mount's unknowns, directions and poses."""

    camera_pose: str                      # the unknown the targets apply to
    directions: tuple[str, ...]           # its readable tangent axes [rot x3, trans x3]
    pose_kinds: dict                      # advice text -> virtual pose kind (about the target's centre, camera axes)
    mix: str
    barely_moves: str
    one_axis: str
    variety: str


MOUNT_WORDS = {
    EYE_TO_HAND: MountWords(
        "T_camera_base",
        tuple([f"rotation of T_camera_base about the camera's {a} axis" for a in "xyz"]
              + [f"translation of T_camera_base along the camera's {a} axis" for a in "xyz"]),
        {"more rotation of the marker about the camera's x axis (tilt it up/down)": ("rot", 0),
         "more rotation of the marker about the camera's y axis (turn it left/right)": ("rot", 1),
         "more rotation of the marker about the camera's z axis (roll it in the image)": ("rot", 2),
         "the marker spread more across the image (camera x)": ("trans", 0),
         "the marker spread more across the image (camera y)": ("trans", 1),
         "the marker nearer to and farther from the camera": ("trans", 2)},
        "a mix of marker tilts about the camera's x and y axes, rolls and positions",
        "the marker barely moves",
        "the flange rotates about one axis only: rotate it about at least two non-parallel axes "
        "(e.g. tilt the marker +-30 deg about the camera's x and y axes) and move it across the view",
        "move the marker across the view and tilt it +-30 deg about two or more axes between poses"),
    EYE_IN_HAND: MountWords(
        "T_flange_camera",
        tuple([f"rotation of T_flange_camera about the flange's {a} axis" for a in "xyz"]
              + [f"translation of T_flange_camera along the flange's {a} axis" for a in "xyz"]),
        {"the camera tilted more about its x axis while it looks at the target (views from above and below "
         "it)": ("rot", 0),
         "the camera turned more about its y axis around the target (views from its left and right)": ("rot", 1),
         "the camera rolled more about its viewing axis": ("rot", 2),
         "the target seen more across the image (camera x)": ("trans", 0),
         "the target seen more across the image (camera y)": ("trans", 1),
         "the camera nearer to and farther from the target": ("trans", 2)},
        "a mix of camera tilts and rolls around the target and of distances",
        "the camera barely moves",
        "the flange rotates about one axis only: rotate it about at least two non-parallel axes "
        "(e.g. view the target from +-30 deg about the camera's x and y axes) and move the camera around it",
        "move the camera around the target and tilt it +-30 deg about two or more axes between poses"),
}


@dataclass(frozen=True)
class Targets:
    """What 'good' means for the camera pose (T_camera_base, T_flange_camera): a std per axis at most these."""

    translation_mm: float = 1.0
    rotation_deg: float = 0.1

    def scale(self) -> np.ndarray:
        """Tangent units (rad, m) per target: [rot x3, trans x3]."""
        return np.array([np.radians(self.rotation_deg)] * 3 + [self.translation_mm / 1000] * 3)


@dataclass
class Verdict:
    verdict: str                          # "good", "needs more poses", "degenerate"
    advice: str
    more_poses: int = 0
    weakest: str = ""
    std_translation_mm: list[float] = field(default_factory=list)     # the camera pose (readable axes)
    std_rotation_deg: list[float] = field(default_factory=list)
    std_target_translation_mm: list[float] = field(default_factory=list)   # T_flange_marker / T_base_target
    std_target_rotation_deg: list[float] = field(default_factory=list)


def readable_covariance(cov: np.ndarray, X: np.ndarray, Y: np.ndarray, mount: str = EYE_TO_HAND) -> np.ndarray:
    """(12, 12) covariance in the readable frames of mount.readable_jacobian (eye-to-hand: [X rot, X trans]
    camera axes and [Y rot, Y trans] flange axes)."""
    D = readable_jacobian(mount, X, Y)
    return D @ cov[:12, :12] @ D.T


def standard_deviations(cov: np.ndarray, X: np.ndarray, Y: np.ndarray, mount: str = EYE_TO_HAND
                        ) -> dict[str, list[float]]:
    s = np.sqrt(np.clip(np.diag(readable_covariance(cov, X, Y, mount)), 0, None))
    return {"std_translation_mm": (s[3:6] * 1000).tolist(), "std_rotation_deg": np.degrees(s[0:3]).tolist(),
            "std_target_translation_mm": (s[9:12] * 1000).tolist(),
            "std_target_rotation_deg": np.degrees(s[6:9]).tolist()}


def normalized_camera_covariance(info: np.ndarray, X: np.ndarray, targets: Targets, mount: str = EYE_TO_HAND
                                 ) -> np.ndarray:
    """(6, 6) covariance of the camera pose (eye-to-hand: T_camera_base, camera axes; eye-in-hand:
    T_flange_camera, flange axes) divided by the targets; eigenvalue 1 = on target.

    ``info`` is over [X, Y] (12) or [X, Y, intrinsics] (16); X comes first."""
    cov = np.linalg.inv(info)[:6, :6]
    D = readable_jacobian(mount, X, X)[:6, :6]
    c = D @ cov @ D.T
    s = 1.0 / targets.scale()
    return c * np.outer(s, s)


def rotation_spread_deg(T_base_flanges: np.ndarray) -> np.ndarray:
    """Singular values (RMS over frames, deg) of the flange rotations relative to their mean: how much
    and about how many independent axes the flange turns."""
    Rs = np.asarray(T_base_flanges)[:, :3, :3]
    R_mean = nearest_rotation(Rs.sum(axis=0))       # chordal L2 mean
    rv = np.array([rotvec_from_matrix(R_mean.T @ R) for R in Rs])
    return np.degrees(np.linalg.svd(rv, compute_uv=False) / np.sqrt(len(rv)))


def virtual_pose_information(X: np.ndarray, Y: np.ndarray, T_chains: np.ndarray, points_m: np.ndarray,
                             camera: CameraIntrinsics, sigma_px: float, kind: tuple[str, int],
                             angle_deg: float = 30.0, shift_m: float = 0.15, intrinsics: bool = False
                             ) -> np.ndarray | None:
    """Mean information one more pose of ``kind`` would add, made from each current pose (chain poses A_i)
    by rotating the target about its centre (camera axes) by +-angle or shifting it by +-shift relative to
    the camera; None if none stays usable."""
    centre_m = points_m.mean(axis=0)
    infos = []
    for A in T_chains:
        T_cm = X @ A @ Y
        c = transform_points(T_cm, centre_m)[0]
        for sign in (-1.0, 1.0):
            if kind[0] == "rot":
                R = matrix_from_rotvec(np.eye(3)[kind[1]] * np.radians(angle_deg) * sign)
                M = make_transform(R, c - R @ c)
            else:
                M = make_transform(np.eye(3), np.eye(3)[kind[1]] * shift_m * sign)
            T_new = M @ T_cm
            pc = transform_points(T_new, points_m)
            if np.any(pc[:, 2] < 0.2):
                continue
            A_new = invert(X) @ T_new @ invert(Y)
            infos.append(information_matrix(X, Y, [A_new], [points_m], camera, sigma_px, intrinsics))
    return np.mean(infos, axis=0) if infos else None


def poses_needed(info: np.ndarray, gain: np.ndarray, X: np.ndarray, targets: Targets, limit: int = 1000,
                 mount: str = EYE_TO_HAND) -> int:
    """Fewest extra poses, each adding ``gain``, for every camera-pose std to meet the targets
    (``limit + 1`` if even ``limit`` would not)."""
    def ok(m):
        return np.linalg.eigvalsh(normalized_camera_covariance(info + m * gain, X, targets, mount)).max() <= 1.0

    if not ok(limit):
        return limit + 1
    lo, hi = 0, 1
    while not ok(hi):
        lo, hi = hi, hi * 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if ok(mid) else (mid, hi)
    return hi


def judge(cov: np.ndarray | None, X: np.ndarray, Y: np.ndarray, T_base_flanges: np.ndarray, points_m: np.ndarray,
          camera: CameraIntrinsics, sigma_px: float, targets: Targets = Targets(),
          covariance_error: str = "", mount: str = EYE_TO_HAND) -> Verdict:
    """The verdict for an estimate (X, Y of ``mount``), its covariance (None: singular) and the flange poses
    it came from.

    ``points_m``: the target's corners (target frame) used for the virtual poses of the advice."""
    words = MOUNT_WORDS[check_mount(mount)]
    n = len(T_base_flanges)
    chains = np.array([chain_pose(mount, T) for T in T_base_flanges])
    spread = rotation_spread_deg(T_base_flanges)
    positions = np.asarray(T_base_flanges)[:, :3, 3]
    moved_m = float(np.sqrt(np.mean(np.sum((positions - positions.mean(0)) ** 2, axis=1))))
    if cov is None:
        return Verdict("degenerate", "the poses do not determine the calibration (singular information"
                       + (f": {covariance_error}" if covariance_error else "") + "); "
                       + _variety_advice(spread, words))
    stds = standard_deviations(cov, X, Y, mount)
    with_k = cov.shape[0] == 16          # intrinsics refined too: their uncertainty stays in the prediction
    info = np.linalg.inv(cov)
    info = 0.5 * (info + info.T)
    C = normalized_camera_covariance(info, X, targets, mount)
    w, V = np.linalg.eigh(C)
    weakest = words.directions[int(np.argmax(np.abs(V[:, -1])))]
    worst = float(np.sqrt(max(w[-1], 0.0)))
    info_n = np.linalg.eigvalsh(np.linalg.inv(C))
    if spread[0] < 3.0 or moved_m < 0.01:
        return Verdict("degenerate", f"{words.barely_moves} (flange rotation spread {spread[0]:.1f} deg RMS, "
                       f"position spread {moved_m * 1000:.0f} mm RMS); " + _variety_advice(spread, words),
                       0, weakest, **stds)
    if spread[1] < 1.0 or worst > 100.0 or info_n.min() / info_n.max() < 1e-10:
        return Verdict("degenerate", f"the poses barely constrain the {weakest} (std {worst:.0f}x the target); "
                       + _variety_advice(spread, words), 0, weakest, **stds)
    if worst <= 1.0:
        return Verdict("good", f"all {words.camera_pose} standard deviations within {targets.translation_mm:g} mm "
                       f"and {targets.rotation_deg:g} deg", 0, weakest, **stds)
    best_kind, best_m = "", 10 ** 9
    gains = {}
    for name, kind in words.pose_kinds.items():
        gain = virtual_pose_information(X, Y, chains, points_m, camera, sigma_px, kind, intrinsics=with_k)
        if gain is not None:
            gains[name] = gain
            m = poses_needed(info, gain, X, targets, mount=mount)
            if m < best_m:
                best_kind, best_m = name, m
    if gains:  # a mix of every kind is often better than any one
        m_mix = poses_needed(info, np.mean(list(gains.values()), axis=0), X, targets, mount=mount)
        if m_mix < best_m:
            best_kind, best_m = words.mix, m_mix
    if best_m > 1000:
        return Verdict("degenerate", f"even 1000 more poses of any kind would not reach the targets for the "
                       f"{weakest} (std {worst:.1f}x the target); " + _variety_advice(spread, words),
                       0, weakest, **stds)
    return Verdict("needs more poses", f"about {best_m} more pose{'s' if best_m != 1 else ''} with {best_kind} "
                   f"(now {n} poses; the weakest "
                   f"direction is the {weakest}, std {worst:.1f}x the target)", best_m, weakest, **stds)


def _variety_advice(spread_deg: np.ndarray, words: MountWords) -> str:
    return words.one_axis if spread_deg[1] < 1.0 else words.variety


def draw_overlay(rgb: np.ndarray, detected_px: np.ndarray | None, predicted_px: np.ndarray | None,
                 camera: CameraIntrinsics, T_camera_marker: np.ndarray | None, axis_m: float, text: str,
                 rejected: bool = False) -> np.ndarray:
    """One frame: detected corners (green circles), the final estimate's reprojection (red crosses), the
    marker axes at the estimate, and a line of text. Returns an RGB image."""
    img = np.ascontiguousarray(rgb.copy())
    if img.ndim == 2:
        img = cv2.cvtColor(img, cv2.COLOR_GRAY2RGB)
    if T_camera_marker is not None and T_camera_marker[2, 3] > 0:
        rvec, _ = cv2.Rodrigues(T_camera_marker[:3, :3])
        level = cv2.utils.logging.getLogLevel()
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)  # axes leaving the frame are fine here
        try:
            cv2.drawFrameAxes(img, camera.K, camera.dist, rvec, T_camera_marker[:3, 3], axis_m, 1)
        finally:
            cv2.utils.logging.setLogLevel(level)
    if detected_px is not None:
        for u, v in detected_px:
            cv2.circle(img, (int(round(u)), int(round(v))), 4, (0, 220, 0), 1, cv2.LINE_AA)
    if predicted_px is not None:
        for u, v in predicted_px:
            if np.all(np.isfinite([u, v])):
                cv2.drawMarker(img, (int(round(u)), int(round(v))), (255, 40, 40), cv2.MARKER_CROSS, 7, 1)
    colour = (255, 60, 60) if rejected else (255, 255, 255)
    cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 3, cv2.LINE_AA)
    cv2.putText(img, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, colour, 1, cv2.LINE_AA)
    return img
