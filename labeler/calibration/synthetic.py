"""Synthetic calibration captures with known truth (tests and benchmarks).

A ``Scene`` is a fixed camera (``T_camera_base``), a marker on the flange (``T_flange_marker``) and a robot.
It gives (a) analytic corner projections with optional pixel noise and (b) images: the marker texture warped
through the plane's homography onto a grey background (2x supersampled, then area-averaged; lens distortion
by remapping a pinhole rendering along each pixel's ray), written as a capture folder (contract session).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..camera import CameraIntrinsics, in_image, project_points, undistorted_rays
from ..dataset import write_image
from ..kinematics import RobotModel
from ..transforms import look_at, make_transform, matrix_from_rotvec, transform_points
from .targets import MarkerSpec, marker_texture


@dataclass
class Scene:
    """Known truth of a capture: robot, camera intrinsics, marker spec and the two transforms."""

    robot: RobotModel
    camera: CameraIntrinsics
    spec: MarkerSpec
    T_camera_base: np.ndarray
    T_flange_marker: np.ndarray

    def T_camera_marker(self, T_base_flange: np.ndarray) -> np.ndarray:
        return self.T_camera_base @ T_base_flange @ self.T_flange_marker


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


def marker_view_ok(scene: Scene, T_base_flange: np.ndarray, max_angle_deg: float = 60.0,
                   margin_px: float = 8.0, min_height_m: float = 0.05) -> bool:
    """Whether the marker faces the camera (normal within ``max_angle_deg`` of the viewing ray), all its
    corners are in the image, and the flange is above the floor."""
    if T_base_flange[2, 3] < min_height_m:
        return False
    T_cm = scene.T_camera_marker(T_base_flange)
    centre_m = np.mean(scene.spec.object_points(), axis=0)
    centre_c = transform_points(T_cm, centre_m)[0]
    if centre_c[2] < 0.2:
        return False
    normal = T_cm[:3, 2] * (1.0 if scene.spec.kind == "aruco" else -1.0)  # face normal towards the viewer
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
    """``count`` random joint configurations (within limits, narrowed to +-pi) whose marker is in view.

    Returns (count, dof) joint values (rad) and (count, 4, 4) ``T_base_flange``."""
    lo, hi = q_range or (np.maximum(scene.robot.lower_limits, -np.pi), np.minimum(scene.robot.upper_limits, np.pi))
    qs, Ts = [], []
    for _ in range(max_tries):
        q = rng.uniform(lo, hi)
        T = scene.robot.fk(q).T_base_flange
        if marker_view_ok(scene, T, max_angle_deg):
            qs.append(q)
            Ts.append(T)
            if len(qs) == count:
                return np.array(qs), np.array(Ts)
    raise RuntimeError(f"found only {len(qs)} of {count} configurations with the marker in view")


def project_corners(scene: Scene, T_base_flange: np.ndarray, noise_px: float = 0.0,
                    rng: np.random.Generator | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Analytic corner projections for one pose: (ids, uv_px) of every corner, with Gaussian pixel noise."""
    obj = scene.spec.object_points()
    uv = project_points(scene.camera, transform_points(scene.T_camera_marker(T_base_flange), obj))
    if noise_px > 0:
        uv = uv + (rng or np.random.default_rng()).normal(0.0, noise_px, uv.shape)
    return np.arange(len(obj)), uv


def render_marker_image(scene: Scene, T_base_flange: np.ndarray, background: int = 128,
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


def write_capture(folder: str | Path, scene: Scene, qs: np.ndarray, images: list[np.ndarray] | None = None,
                  robot_name: str | None = None, truth: bool = True) -> Path:
    """Write a calibration capture (session.json with ``marker``, joints.csv, rgb/) and, with ``truth``,
    ``truth.json`` beside it (``T_camera_base``, ``T_flange_marker``). Renders images if none are given."""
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
            "marker": scene.spec.to_json()}
    (folder / "session.json").write_text(json.dumps(meta, indent=2) + "\n")
    if truth:
        (folder / "truth.json").write_text(json.dumps({"T_camera_base": scene.T_camera_base.tolist(),
                                                       "T_flange_marker": scene.T_flange_marker.tolist()}) + "\n")
    return folder
