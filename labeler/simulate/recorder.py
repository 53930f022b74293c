"""Write a synthetic session (RGB-D + joints + session.json) and its truth.json.

The scene: the robot on a floor in front of a wall, lit by a directional light, seen by a fixed camera placed
around the robot; in some frames a person-like shape (cylinder body, sphere head) walks between camera and
robot. Depth carries distance-dependent noise and 1 mm quantisation; colour carries sensor noise. Truth is
rendered from the same scene: the robot pixels that the camera actually sees (occluder pixels excluded).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh

from ..camera import CameraIntrinsics, project_points, preset
from ..dataset import atomic_folder
from ..kinematics import RobotModel
from ..meshes import geometry_meshes
from ..render import Renderer
from ..robots import RobotSpec, robot_spec
from ..transforms import invert, look_at, make_transform, transform_points


@dataclass
class SimulateConfig:
    robot: str = "ur5"
    frames: int = 40
    seed: int = 0
    camera: CameraIntrinsics | None = None
    distance_m: tuple[float, float] = (1.3, 2.0)
    occluder_probability: float = 0.35
    depth_noise: bool = True


def random_camera_pose(rng: np.random.Generator, reach_m: float, distance_m: tuple[float, float]) -> np.ndarray:
    """``T_base_camera`` (OpenCV camera) around the robot, looking at its working volume."""
    d = rng.uniform(*distance_m) * max(reach_m, 0.6) / 0.85
    azimuth = rng.uniform(-np.pi, np.pi)
    height = rng.uniform(0.4, 1.6)
    eye = np.array([d * np.cos(azimuth), d * np.sin(azimuth), height])
    target = np.array([0.0, 0.0, 0.35 * reach_m / 0.85]) + rng.normal(0, 0.05, 3)
    return look_at(eye, target)


def joint_trajectory(rng: np.random.Generator, model: RobotModel, frames: int, step_frames: int = 8,
                     min_height_m: float = 0.08) -> np.ndarray:
    """(frames, n) joint values moving smoothly between random waypoints within the limits (UR's +-2 pi
    ranges narrowed to +-pi, which covers every pose), every frame keeping joints and flange above the floor."""
    lo, hi = np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)

    def above_floor(q):
        fk = model.fk(q)
        return fk.joints_base_m[1:, 2].min() > min_height_m and fk.T_base_flange[2, 3] > min_height_m

    s = np.linspace(0, 1, step_frames, endpoint=False)[:, None]
    s = s * s * (3 - 2 * s)
    way = [np.zeros(len(lo))]
    while not above_floor(way[0]):
        way[0] = rng.uniform(lo, hi)
    out = []
    while len(out) < frames:
        for _ in range(200):
            nxt = rng.uniform(lo, hi)
            seg = way[-1] * (1 - s) + nxt * s
            if all(above_floor(q) for q in seg[1:]) and above_floor(nxt):
                break
        out.extend(seg)
        way.append(nxt)
    return np.array(out[:frames])


def kinect_depth_noise_std_m(z_m: np.ndarray) -> np.ndarray:
    """Axial noise of a Kinect v2 (1.5 mm at 1 m, growing quadratically; Fankhauser et al. 2015)."""
    return 0.0015 * np.asarray(z_m) ** 2


def _plane(size_xy: tuple[float, float], color, thickness: float = 0.01) -> trimesh.Trimesh:
    box = trimesh.creation.box(extents=[size_xy[0], size_xy[1], thickness])
    box.visual.face_colors = np.array([*color, 255], dtype=np.uint8)
    return box


def _person(rng: np.random.Generator) -> list[trimesh.Trimesh]:
    body = trimesh.creation.cylinder(radius=0.18, height=1.2)
    body.apply_translation([0, 0, 0.6])
    head = trimesh.creation.icosphere(radius=0.12)
    head.apply_translation([0, 0, 1.35])
    color = np.array([*rng.integers(30, 220, 3), 255], dtype=np.uint8)
    for m in (body, head):
        m.visual.face_colors = color
    return [body, head]


def simulate_session(config: SimulateConfig, out: Path, overwrite: bool = False, progress=None) -> Path:
    """Write ``out/session`` and ``out/truth.json``; returns ``out``."""

    rng = np.random.default_rng(config.seed)
    spec: RobotSpec = robot_spec(config.robot)
    model = RobotModel(spec)
    camera = config.camera or preset("kinect_v2")
    reach = float(np.max(np.linalg.norm(model.fk(np.zeros(model.dof)).joints_base_m, axis=1)))
    T_base_camera = random_camera_pose(rng, reach, config.distance_m)
    T_camera_base = invert(T_base_camera)
    qs = joint_trajectory(rng, model, config.frames)

    renderer = Renderer(camera)
    renderer.add_object("robot", geometry_meshes(model.visual))
    floor_color = rng.integers(60, 200, 3)
    wall_color = rng.integers(60, 230, 3)
    renderer.add_object("floor", [[_plane((8, 8), floor_color)]])
    renderer.add_object("wall", [[_plane((8, 4), wall_color)]])
    renderer.add_object("person", [_person(rng)])
    renderer.set_poses("floor", [T_camera_base @ make_transform(np.eye(3), [0, 0, -0.006])])
    # wall behind the robot, facing the camera
    away = -T_base_camera[:2, 3] / np.linalg.norm(T_base_camera[:2, 3])
    wall_R = np.column_stack([[-away[1], away[0], 0], [0, 0, 1], [away[0], away[1], 0]])
    T_base_wall = make_transform(wall_R, [*(away * 2.5), 2.0])
    renderer.set_poses("wall", [T_camera_base @ T_base_wall])
    light_dir = look_at(T_base_camera[:3, 3] + rng.normal(0, 0.5, 3) + [0, 0, 1.5], [0, 0, 0])
    renderer.add_directional_light(T_camera_base @ light_dir, np.clip(rng.normal(1, 0.08, 3), 0.7, 1),
                                   rng.uniform(2.5, 5))
    # person path: a line crossing between camera and robot
    cam_xy = T_base_camera[:2, 3]
    mid = cam_xy * rng.uniform(0.35, 0.6)
    side = np.array([-cam_xy[1], cam_xy[0]]) / np.linalg.norm(cam_xy)
    walking = rng.random() < max(config.occluder_probability, 0.0) * 2

    with atomic_folder(out, overwrite=overwrite) as tmp:
        sess = tmp / "session"
        for sub in ("rgb", "depth"):
            (sess / sub).mkdir(parents=True)
        (tmp / "truth" / "mask").mkdir(parents=True)
        rows, truth_frames = [], []
        for i, q in enumerate(qs):
            fk = model.fk(q)
            renderer.set_poses("robot", T_camera_base @ fk.T_base_geometries)
            phase = (i / max(config.frames - 1, 1)) * 2 - 1
            person_xy = mid + side * phase * 1.6 if walking else np.array([50.0, 50.0])
            renderer.set_poses("person", [T_camera_base @ make_transform(np.eye(3), [*person_xy, 0.0])])
            color, depth = renderer.render_color()
            _, index = renderer.render_depth(["robot", "floor", "wall", "person"])
            mask = index == 1
            depth_m = depth.astype(np.float64)
            if config.depth_noise:
                depth_m = depth_m + rng.normal(size=depth.shape) * kinect_depth_noise_std_m(depth_m)
            depth_mm = np.where(depth > 0, np.round(depth_m * 1000), 0)
            depth_mm[(depth_m > 4.5) | (depth_m < 0.5)] = 0
            rgb = np.clip(color.astype(np.float32) + rng.normal(0, 3.0, color.shape), 0, 255).astype(np.uint8)
            rgb = cv2.GaussianBlur(rgb, (3, 3), 0.6)
            cv2.imwrite(str(sess / "rgb" / f"{i:06d}.png"), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            cv2.imwrite(str(sess / "depth" / f"{i:06d}.png"), depth_mm.astype(np.uint16))
            cv2.imwrite(str(tmp / "truth" / "mask" / f"{i:06d}.png"), mask.astype(np.uint8) * 255)
            joints_cam = transform_points(T_camera_base, fk.joints_base_m)
            rows.append(f"{i}," + ",".join(f"{v:.9f}" for v in q))
            truth_frames.append({"frame": i, "mask": f"truth/mask/{i:06d}.png", "q": q.tolist(),
                                 "joints_camera_m": joints_cam.tolist(),
                                 "base_camera_m": T_camera_base[:3, 3].tolist(),
                                 "joints_px": project_points(camera, joints_cam).tolist()})
            if progress:
                progress(i + 1, config.frames)
        (sess / "joints.csv").write_text("frame," + ",".join(f"q{j}" for j in range(model.dof)) + "\n"
                                          + "\n".join(rows) + "\n")
        (sess / "session.json").write_text(json.dumps(
            {"robot": spec.name, "camera": camera.to_json(), "depth_unit_m": 0.001}, indent=2) + "\n")
        (tmp / "truth.json").write_text(json.dumps(
            {"robot": spec.name, "seed": config.seed, "T_camera_base": T_camera_base.tolist(),
             "frames": truth_frames}) + "\n")
        (tmp / "calibration_true.json").write_text(json.dumps({"T_camera_base": T_camera_base.tolist(),
                                                               "verdict": "good", "source": "simulation truth"},
                                                              indent=2) + "\n")
    renderer.close()
    return out
