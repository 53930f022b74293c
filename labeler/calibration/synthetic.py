"""Synthetic calibration captures with known truth (tests and benchmarks), for both mounts.

A ``Scene`` is a fixed camera (``T_camera_base``), a marker on the flange (``T_flange_marker``) and a robot; an
``EyeInHandScene`` a camera on the flange (``T_flange_camera``) and a target fixed in the base frame
(``T_base_target``). Either gives (a) analytic corner projections with optional pixel noise and (b) images: the
marker texture warped through the plane's homography onto a grey background (2x supersampled, then
area-averaged; lens distortion by remapping a pinhole rendering along each pixel's ray), written as a capture
folder (contract session). Eye-in-hand poses are drawn as camera views of the target and solved for the joints
(``sample_configs``: inverse kinematics), since random joint values seldom point a wrist camera at it.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import cv2
import numpy as np

from ..camera import CameraIntrinsics, in_image, project_points, undistorted_rays
from ..dataset import write_image
from ..kinematics import RobotModel, solve_ik
from ..transforms import invert, look_at, make_transform, matrix_from_rotvec, transform_points
from .mount import EYE_IN_HAND, EYE_TO_HAND
from .targets import MarkerSpec, marker_texture


@dataclass
class Scene:
    """Known truth of an eye-to-hand capture: robot, camera intrinsics, marker spec and the two transforms."""

    robot: RobotModel
    camera: CameraIntrinsics
    spec: MarkerSpec
    T_camera_base: np.ndarray
    T_flange_marker: np.ndarray
    mount: ClassVar[str] = EYE_TO_HAND

    @property
    def X(self) -> np.ndarray:
        return self.T_camera_base

    @property
    def Y(self) -> np.ndarray:
        return self.T_flange_marker

    def T_camera_marker(self, T_base_flange: np.ndarray) -> np.ndarray:
        return self.T_camera_base @ T_base_flange @ self.T_flange_marker

    def truth(self) -> dict:
        return {"T_camera_base": self.T_camera_base.tolist(), "T_flange_marker": self.T_flange_marker.tolist()}


@dataclass
class EyeInHandScene:
    """Known truth of an eye-in-hand capture: robot, camera intrinsics, target spec, the camera's pose on the
    flange and the target's in the base frame."""

    robot: RobotModel
    camera: CameraIntrinsics
    spec: MarkerSpec
    T_flange_camera: np.ndarray
    T_base_target: np.ndarray
    mount: ClassVar[str] = EYE_IN_HAND

    @property
    def X(self) -> np.ndarray:
        return invert(self.T_flange_camera)

    @property
    def Y(self) -> np.ndarray:
        return self.T_base_target

    def T_camera_marker(self, T_base_flange: np.ndarray) -> np.ndarray:
        """``T_camera_target = inv(T_flange_camera) @ inv(T_base_flange) @ T_base_target``."""
        return invert(T_base_flange @ self.T_flange_camera) @ self.T_base_target

    def truth(self) -> dict:
        return {"mount": EYE_IN_HAND, "T_flange_camera": self.T_flange_camera.tolist(),
                "T_base_target": self.T_base_target.tolist()}


def face_normal(spec: MarkerSpec) -> np.ndarray:
    """The printed face's normal in the target frame (ArUco +z; a ChArUco board's z points into it)."""
    return np.array([0.0, 0.0, 1.0 if spec.kind == "aruco" else -1.0])


def target_centre_m(spec: MarkerSpec) -> np.ndarray:
    return np.mean(spec.object_points(), axis=0)


def asymmetric_scene(robot: RobotModel, camera: CameraIntrinsics, spec: MarkerSpec,
                     distance_m: float = 1.4) -> Scene:
    """A camera ``distance_m`` from the workspace, rolled and off-axis, and a marker offset and tilted on the
    flange: no axis aligned, no component zero, so a convention error cannot pass a test."""
    eye = np.array([distance_m * 0.83, -distance_m * 0.55, 0.95])
    T_base_camera = look_at(eye, [0.05, 0.12, 0.35])
    T_base_camera = T_base_camera @ make_transform(matrix_from_rotvec([0.0, 0.0, 0.21]), [0, 0, 0])
    centre = np.array([0.0, 0.0, 0.0])
    if spec.kind == "charuco":  # put the board's centre near the flange axis
        w, h = spec.extent_m()
        centre = np.array([-w / 2, -h / 2, 0.0])
    R_fm = matrix_from_rotvec([0.17, -0.11, 0.61])
    if spec.kind == "charuco":  # OpenCV's board z points into the board: flip it so the face looks outwards
        R_fm = R_fm @ np.diag([1.0, -1.0, -1.0])
    T_flange_marker = make_transform(R_fm, np.array([0.021, -0.033, 0.047]) + R_fm @ centre)
    return Scene(robot, camera, spec, np.linalg.inv(T_base_camera), T_flange_marker)


def asymmetric_hand_scene(robot: RobotModel, camera: CameraIntrinsics, spec: MarkerSpec) -> EyeInHandScene:
    """A camera on a bracket off the flange's axis, tilted and rolled, and a target lying tilted and turned on
    the table in front of the robot: no axis aligned, no component zero."""
    R_fc = matrix_from_rotvec([0.13, -0.19, 0.83])
    T_flange_camera = make_transform(R_fc, [0.043, -0.061, 0.052])
    R_bt = matrix_from_rotvec([0.09, -0.12, 0.47])
    if spec.kind == "charuco":  # the board's printed face looks along its -z: flip it to face up
        R_bt = R_bt @ np.diag([1.0, -1.0, -1.0])
    centre_b = np.array([0.47, -0.23, 0.061])
    T_base_target = make_transform(R_bt, centre_b - R_bt @ target_centre_m(spec))
    return EyeInHandScene(robot, camera, spec, T_flange_camera, T_base_target)


def marker_view_ok(scene: Scene, T_base_flange: np.ndarray, max_angle_deg: float = 60.0,
                   margin_px: float = 8.0, min_height_m: float = 0.05) -> bool:
    """Whether the marker faces the camera (normal within ``max_angle_deg`` of the viewing ray), all its
    corners are in the image, and the flange is above the floor."""
    if T_base_flange[2, 3] < min_height_m:
        return False
    T_cm = scene.T_camera_marker(T_base_flange)
    centre_c = transform_points(T_cm, target_centre_m(scene.spec))[0]
    if centre_c[2] < 0.2:
        return False
    normal = T_cm[:3, :3] @ face_normal(scene.spec)                     # face normal towards the viewer
    cos = float(-normal @ centre_c / np.linalg.norm(centre_c))
    if cos < np.cos(np.radians(max_angle_deg)):
        return False
    uv = project_points(scene.camera, transform_points(T_cm, _outline_m(scene.spec)))
    return bool(np.all(in_image(scene.camera, uv, margin_px)))


def _outline_m(spec: MarkerSpec) -> np.ndarray:
    w, h = spec.extent_m()
    if spec.kind == "aruco":
        return spec.object_points()
    return np.array([[0, 0, 0], [w, 0, 0], [w, h, 0], [0, h, 0.0]])


def sample_configs(scene: Scene, count: int, rng: np.random.Generator, max_angle_deg: float = 60.0,
                   max_tries: int = 20000, q_range: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """``count`` random joint configurations (within limits, narrowed to +-pi) whose marker is in view;
    eye-in-hand: drawn as views of the target (``random_view_configuration``).

    Returns (count, dof) joint values (rad) and (count, 4, 4) ``T_base_flange``."""
    lo, hi = q_range or (np.maximum(scene.robot.lower_limits, -np.pi), np.minimum(scene.robot.upper_limits, np.pi))
    qs, Ts = [], []
    for _ in range(max_tries):
        if scene.mount == EYE_IN_HAND:
            q = random_view_configuration(scene, rng, max_angle_deg, q_range=(lo, hi))
            if q is None:
                continue
        else:
            q = rng.uniform(lo, hi)
        T = scene.robot.fk(q).T_base_flange
        if marker_view_ok(scene, T, max_angle_deg):
            qs.append(q)
            Ts.append(T)
            if len(qs) == count:
                return np.array(qs), np.array(Ts)
    raise RuntimeError(f"found only {len(qs)} of {count} configurations with the marker in view")


def random_view_camera(rng: np.random.Generator, centre_base_m: np.ndarray, normal_base: np.ndarray,
                       tilt_deg: tuple[float, float] = (0.0, 51.0), distance_m: tuple[float, float] = (0.3, 0.7),
                       aim_spread_m: float = 0.025) -> np.ndarray:
    """A random ``T_base_camera`` looking at a target centred at ``centre_base_m`` whose face looks along
    ``normal_base``: from ``tilt_deg`` off the normal (uniform on the sphere's zone), ``distance_m`` away,
    aimed ``aim_spread_m`` (1 sigma, per axis) off the centre, at any roll."""
    normal = np.asarray(normal_base, float) / np.linalg.norm(normal_base)
    cos_lo, cos_hi = np.cos(np.radians(tilt_deg[1])), np.cos(np.radians(tilt_deg[0]))
    tilt = np.arccos(rng.uniform(cos_lo, cos_hi))
    side = np.cross(normal, rng.normal(size=3))
    side /= np.linalg.norm(side)
    eye = centre_base_m + rng.uniform(*distance_m) * (np.cos(tilt) * normal + np.sin(tilt) * side)
    aim = centre_base_m + rng.normal(0.0, aim_spread_m, 3)
    up = rng.normal(size=3)                          # any roll about the viewing axis
    while np.linalg.norm(np.cross(aim - eye, up)) < 1e-3 * np.linalg.norm(aim - eye) * np.linalg.norm(up):
        up = rng.normal(size=3)
    return look_at(eye, aim, up)


def random_view_configuration(scene: EyeInHandScene, rng: np.random.Generator, max_angle_deg: float = 60.0,
                              distance_m: tuple[float, float] = (0.3, 0.7),
                              q_range: tuple[np.ndarray, np.ndarray] | None = None, seeds: int = 3
                              ) -> np.ndarray | None:
    """Joint values that put the hand camera at a random view of the target (``random_view_camera``: within
    0.85 ``max_angle_deg`` of its normal, aimed a quarter of its size off its centre), by
    inverse kinematics from a few random starts; None if no start reaches it within the limits."""
    model = scene.robot
    lo, hi = q_range or (np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi))
    centre = transform_points(scene.T_base_target, target_centre_m(scene.spec))[0]
    T_base_camera = random_view_camera(rng, centre, scene.T_base_target[:3, :3] @ face_normal(scene.spec),
                                       (0.0, 0.85 * max_angle_deg), distance_m, 0.25 * max(scene.spec.extent_m()))
    goal = T_base_camera @ invert(scene.T_flange_camera)
    for _ in range(seeds):
        q = solve_ik(model, goal, rng.uniform(lo, hi))
        if q is not None:
            return q
    return None


def project_corners(scene: Scene | EyeInHandScene, T_base_flange: np.ndarray, noise_px: float = 0.0,
                    rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic corner projections for one pose: (ids, uv_px) of every corner, with Gaussian pixel noise."""
    obj = scene.spec.object_points()
    uv = project_points(scene.camera, transform_points(scene.T_camera_marker(T_base_flange), obj))
    if noise_px > 0:
        uv = uv + (rng or np.random.default_rng()).normal(0.0, noise_px, uv.shape)
    return np.arange(len(obj)), uv


def render_marker_image(scene: Scene | EyeInHandScene, T_base_flange: np.ndarray, background: int = 128,
                        noise_grey: float = 0.0, rng: np.random.Generator | None = None) -> np.ndarray:
    """An 8-bit grey image of the marker at this pose on a flat grey background."""
    cam = scene.camera
    T_cm = scene.T_camera_marker(T_base_flange)
    if cam.has_distortion:
        pad = cam.width // 3
        pinhole = CameraIntrinsics(cam.width + 2 * pad, cam.height + 2 * pad, cam.fx, cam.fy, cam.cx + pad,
                                   cam.cy + pad)
    else:
        pad, pinhole = 0, cam
    big = pinhole.scaled(2)
    side_px = np.linalg.norm(np.diff(project_points(big, transform_points(T_cm, _outline_m(scene.spec)))[:2], axis=0))
    w_m = scene.spec.extent_m()[0]
    # texture about 1.5x the supersampled image's resolution; ChArUco needs >= ~8 px per marker bit
    min_ppm = 60.0 / scene.spec.marker_m if scene.spec.kind == "charuco" else 200.0
    texture, to_px = marker_texture(scene.spec, px_per_m=max(float(side_px) / w_m * 1.5, min_ppm))
    # plane (x, y, 1) -> image: K [r1 r2 t]; texture px -> plane: inv(to_px)
    H_img_plane = big.K @ np.column_stack([T_cm[:3, 0], T_cm[:3, 1], T_cm[:3, 3]])
    H = H_img_plane @ np.linalg.inv(to_px)
    warped = cv2.warpPerspective(texture.astype(np.float32), H, (big.width, big.height), flags=cv2.INTER_LINEAR,
                                 borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    image = np.where(warped < 0, float(background), warped).astype(np.float32)
    image = cv2.resize(image, (pinhole.width, pinhole.height), interpolation=cv2.INTER_AREA)
    if cam.has_distortion:
        rays = undistorted_rays(cam)
        map_x = (rays[..., 0] * pinhole.fx + pinhole.cx).astype(np.float32)
        map_y = (rays[..., 1] * pinhole.fy + pinhole.cy).astype(np.float32)
        image = cv2.remap(image, map_x, map_y, cv2.INTER_LINEAR, borderValue=float(background))
    if noise_grey > 0:
        image = image + (rng or np.random.default_rng()).normal(0, noise_grey, image.shape)
    return np.clip(np.round(image), 0, 255).astype(np.uint8)


def write_capture(folder: str | Path, scene: Scene | EyeInHandScene, qs: np.ndarray,
                  images: list[np.ndarray] | None = None, robot_name: str | None = None, truth: bool = True) -> Path:
    """Write a calibration capture (session.json with ``marker`` and ``mount``, joints.csv, rgb/) and, with
    ``truth``, ``truth.json`` beside it (``Scene.truth``: the mount's two transforms). Renders images if none
    are given."""
    folder = Path(folder)
    (folder / "rgb").mkdir(parents=True, exist_ok=True)
    rows = []
    for i, q in enumerate(qs):
        image = images[i] if images is not None else render_marker_image(scene, scene.robot.fk(q).T_base_flange)
        write_image(folder / "rgb" / f"{i:06d}.png", image)
        rows.append(f"{i}," + ",".join(f"{v:.12f}" for v in q))
    (folder / "joints.csv").write_text("frame," + ",".join(f"q{j}" for j in range(len(qs[0]))) + "\n"
                                       + "\n".join(rows) + "\n")
    meta = {"robot": robot_name or scene.robot.spec.name, "camera": scene.camera.to_json(),
            "marker": scene.spec.to_json(), "mount": scene.mount}
    (folder / "session.json").write_text(json.dumps(meta, indent=2) + "\n")
    if truth:
        (folder / "truth.json").write_text(json.dumps(scene.truth()) + "\n")
    return folder
