"""Joint configurations for simulated recordings: random within limits, free of self-collision, above the
floor, moving smoothly between waypoints as a robot program would; and calibration-capture poses that show
the target to the camera (a fixed camera seeing the flange's marker, or a hand camera seeing a fixed target)."""

from __future__ import annotations

import numpy as np

from ..camera import CameraIntrinsics, project_points
from ..collision import SelfCollision
from ..kinematics import RobotModel
from ..transforms import transform_points


def sampling_limits(model: RobotModel) -> tuple[np.ndarray, np.ndarray]:
    """Joint limits narrowed to +-pi (UR's +-2 pi ranges repeat every pose)."""
    return np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)


def is_valid(model: RobotModel, checker: SelfCollision, q: np.ndarray, min_height_m: float = 0.08) -> bool:
    """Within limits, joints (but the first, on the floor) and flange above the floor, no self-collision."""
    if not np.all(model.within_limits(q)):
        return False
    fk = model.fk(q)
    if fk.joints_base_m[1:, 2].min() <= min_height_m or fk.T_base_flange[2, 3] <= min_height_m:
        return False
    return not checker.collides(q)


def random_configuration(rng: np.random.Generator, model: RobotModel, checker: SelfCollision,
                         tries: int = 2000) -> np.ndarray:
    lo, hi = sampling_limits(model)
    for _ in range(tries):
        q = rng.uniform(lo, hi)
        if is_valid(model, checker, q):
            return q
    raise RuntimeError(f"no valid configuration of {model.spec.name} found in {tries} tries")


def joint_trajectory(rng: np.random.Generator, model: RobotModel, checker: SelfCollision, frames: int,
                     step_frames: tuple[int, int] = (6, 14), waypoint=None) -> np.ndarray:
    """(frames, n) joint values (rad) moving smoothly (smoothstep) between random valid waypoints
    (``waypoint()``, default ``random_configuration``); every frame is valid (segments through a collision
    are re-drawn)."""
    waypoint = waypoint or (lambda: random_configuration(rng, model, checker))
    out = [waypoint()]
    while len(out) < frames:
        n = int(rng.integers(step_frames[0], step_frames[1] + 1))
        s = np.linspace(0, 1, n + 1)[1:, None]
        s = s * s * (3 - 2 * s)
        for _ in range(100):
            nxt = waypoint()
            seg = out[-1] * (1 - s) + nxt * s
            if all(is_valid(model, checker, q) for q in seg):
                break
        else:
            seg = np.repeat(out[-1][None], n, axis=0)  # hold still rather than pass through a collision
        out.extend(seg)
    return np.array(out[:frames])


def marker_view(camera: CameraIntrinsics, T_camera_marker: np.ndarray, corners_marker: np.ndarray,
                front_normal_marker: np.ndarray) -> tuple[float, bool, np.ndarray]:
    """(angle between the marker's front normal and the direction to the camera (deg), all corners in the
    image, corner pixels)."""
    n_cam = T_camera_marker[:3, :3] @ front_normal_marker
    to_cam = -T_camera_marker[:3, 3] / np.linalg.norm(T_camera_marker[:3, 3])
    angle = float(np.degrees(np.arccos(np.clip(n_cam @ to_cam, -1, 1))))
    px = project_points(camera, transform_points(T_camera_marker, corners_marker))
    inside = bool(np.all(np.isfinite(px)) and np.all((px >= 4) & (px <= [camera.width - 5, camera.height - 5])))
    return angle, inside, px


def capture_configurations(rng: np.random.Generator, model: RobotModel, checker: SelfCollision,
                           camera: CameraIntrinsics, camera_marker, corners_marker: np.ndarray,
                           front_normal_marker: np.ndarray, count: int, poor_count: int, max_angle_deg: float = 50.0,
                           max_distance_m: float = 1.4, visible_fraction=None, tries: int = 20000, propose=None
                           ) -> tuple[np.ndarray, list[str]]:
    """``count`` joint configurations for a calibration capture: ``count - poor_count`` show the marker
    facing the camera (within ``max_angle_deg``, fully in frame, within ``max_distance_m``), ``poor_count``
    show it badly (grazing, turned away, partly out of frame or hidden behind the arm), as in real captures.
    ``camera_marker(q)`` is the target's pose in the camera at q (``T_camera_marker``); ``propose()`` a
    candidate configuration or None (default: a random valid one); ``visible_fraction(q)``, if given, tells
    how much of the marker the arm leaves in view; facing poses need 98 %. Returns (q, kinds)."""
    good, poor = [], []
    for _ in range(tries):
        if len(good) >= count - poor_count and len(poor) >= poor_count:
            break
        q = random_configuration(rng, model, checker) if propose is None else propose()
        if q is None:
            continue
        T_camera_marker = camera_marker(q)
        angle, inside, _ = marker_view(camera, T_camera_marker, corners_marker, front_normal_marker)
        dist = float(np.linalg.norm(T_camera_marker[:3, 3]))
        if inside and angle < max_angle_deg and dist < max_distance_m:
            seen = 1.0 if visible_fraction is None else visible_fraction(q)
            if seen >= 0.98 and len(good) < count - poor_count:
                good.append((q, "facing"))
            elif seen < 0.6 and len(poor) < poor_count:
                poor.append((q, "hidden behind the arm"))
        elif len(poor) < poor_count and dist < max_distance_m * 1.3:
            if inside and 65 < angle < 85:
                poor.append((q, "grazing"))
            elif angle > 100:
                poor.append((q, "turned away"))
            elif not inside and angle < max_angle_deg:
                poor.append((q, "partly out of frame"))
    if len(good) < count - poor_count:
        raise RuntimeError(f"found only {len(good)} of {count - poor_count} capture poses facing the camera; "
                           "the camera may be too far from the robot")
    items = good + poor
    order = rng.permutation(len(items))
    return np.array([items[i][0] for i in order]), [items[i][1] for i in order]


def hand_view_proposer(rng: np.random.Generator, model: RobotModel, checker: SelfCollision,
                       T_flange_camera: np.ndarray, centre_base_m: np.ndarray, normal_base: np.ndarray,
                       distance_m: tuple[float, float], max_angle_deg: float, poor_share: float = 0.3,
                       aim_spread_m: float = 0.04):
    """``propose()`` for a hand camera's capture: a random view of the target (mostly facing it, aimed
    ``aim_spread_m`` off its centre; a share ``poor_share`` grazing or aimed far off it) solved for the joints
    by inverse kinematics; None where the view is out of reach, leaves the limits, goes below the floor or
    collides."""
    from ..calibration.synthetic import random_view_camera
    from ..kinematics import solve_ik
    from ..transforms import invert

    lo, hi = sampling_limits(model)
    T_camera_flange = invert(T_flange_camera)

    def propose() -> np.ndarray | None:
        poor = rng.random() < poor_share
        tilt = (62.0, 84.0) if poor and rng.random() < 0.5 else (0.0, 0.85 * max_angle_deg)
        spread = 0.35 * distance_m[1] if poor else aim_spread_m
        T_base_camera = random_view_camera(rng, centre_base_m, normal_base, tilt, distance_m, spread)
        q = solve_ik(model, T_base_camera @ T_camera_flange, rng.uniform(lo, hi))
        return q if q is not None and is_valid(model, checker, q) else None

    return propose


def first_proposal(propose, tries: int = 2000) -> np.ndarray:
    """The first configuration ``propose()`` returns (it returns None for a miss)."""
    for _ in range(tries):
        q = propose()
        if q is not None:
            return q
    raise RuntimeError(f"no configuration found in {tries} tries")
