"""A simulated recording's scene: camera placement, room (floor, walls, textures), lights, people walking
through, and optionally a second, unlabelled robot. ``random_scene`` draws one (all poses in the robot's
base frame); ``SceneRenderer`` builds it in pyrender and poses it frame by frame."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh
from PIL import Image

from ..camera import CameraIntrinsics
from ..kinematics import RobotModel, robot_reach_m  # noqa: F401 (robot_reach_m: used as sc.robot_reach_m)
from ..meshes import geometry_meshes
from ..render import Renderer
from ..transforms import invert, look_at, make_transform
from .backgrounds import random_texture


@dataclass
class Light:
    T_base_light: np.ndarray   # OpenCV-style frame; the light shines along its z axis
    color_rgb: tuple[float, float, float]
    intensity: float


@dataclass
class Plane:
    """A textured rectangle (floor or wall), face along +z of ``T_base_plane``."""

    T_base_plane: np.ndarray
    size_m: tuple[float, float]
    texture: np.ndarray
    texture_name: str
    tile_m: float


@dataclass
class PersonPath:
    """A person-like shape walking from ``start_xy`` to ``end_xy`` (base frame, m) over a frame range."""

    start_xy: np.ndarray
    end_xy: np.ndarray
    first_frame: int
    last_frame: int
    height_m: float
    color_rgb: tuple[int, int, int]

    def position(self, frame: int) -> np.ndarray | None:
        if not self.first_frame <= frame <= self.last_frame:
            return None
        s = (frame - self.first_frame) / max(self.last_frame - self.first_frame, 1)
        return self.start_xy * (1 - s) + self.end_xy * s


@dataclass
class SecondRobot:
    """A robot further away that moves but is not labelled."""

    name: str
    T_base_base2: np.ndarray
    q: np.ndarray              # (frames, n)


@dataclass
class SceneSpec:
    """Everything that makes one recording's scene; poses in the labelled robot's base frame."""

    T_base_camera: np.ndarray
    ambient: float
    lights: list[Light]
    planes: list[Plane]
    people: list[PersonPath]
    second_robot: SecondRobot | None
    summary: dict = field(default_factory=dict)


def _textured_plane(size: tuple[float, float], texture: np.ndarray, tile_m: float) -> trimesh.Trimesh:
    w, h = size
    v = np.array([[-w / 2, -h / 2, 0], [w / 2, -h / 2, 0], [w / 2, h / 2, 0], [-w / 2, h / 2, 0]])
    reps = (w / tile_m, h / tile_m)
    uv = np.array([[0, 0], [reps[0], 0], [reps[0], reps[1]], [0, reps[1]]], float)
    mesh = trimesh.Trimesh(v, np.array([[0, 1, 2], [0, 2, 3]]), process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(texture))
    return mesh


def person_meshes(height_m: float, color_rgb) -> list[trimesh.Trimesh]:
    """A person-like shape standing at the origin (z up): legs, torso, arms, head."""
    s = height_m / 1.75
    parts = []
    for x in (-0.09, 0.09):
        leg = trimesh.creation.capsule(radius=0.07 * s, height=0.75 * s)
        leg.apply_translation([x * s, 0, 0.45 * s])
        parts.append(leg)
    torso = trimesh.creation.capsule(radius=0.17 * s, height=0.45 * s)
    torso.apply_scale([1.0, 0.65, 1.0])
    torso.apply_translation([0, 0, 1.15 * s])
    parts.append(torso)
    for x in (-0.26, 0.26):
        arm = trimesh.creation.capsule(radius=0.05 * s, height=0.6 * s)
        arm.apply_translation([x * s, 0, 1.1 * s])
        parts.append(arm)
    head = trimesh.creation.icosphere(radius=0.11 * s)
    head.apply_translation([0, 0, 1.62 * s])
    parts.append(head)
    for p in parts:
        p.visual.face_colors = np.array([*color_rgb, 255], np.uint8)
    return parts


def camera_pose(rng: np.random.Generator, reach_m: float, distance_m: float,
                off_centre: bool = False) -> np.ndarray:
    """``T_base_camera`` at ``distance_m`` from the base, random azimuth and height, looking at the robot's
    working volume (or, with ``off_centre``, past it so the robot sits near an image edge)."""
    azimuth = rng.uniform(-np.pi, np.pi)
    height = float(np.clip(rng.uniform(0.3, 1.9), 0.25, distance_m * 0.95))
    horizontal = np.sqrt(max(distance_m ** 2 - height ** 2, 0.04))
    eye = np.array([horizontal * np.cos(azimuth), horizontal * np.sin(azimuth), height])
    target = np.array([0.0, 0.0, 0.45 * reach_m]) + rng.normal(0, 0.04 * reach_m, 3)
    if off_centre:
        side = np.cross([0, 0, 1.0], target - eye)
        target = target + side / np.linalg.norm(side) * rng.choice([-1, 1]) * rng.uniform(0.3, 0.55) * distance_m
    return look_at(eye, target)


def random_lights(rng: np.random.Generator, T_base_camera: np.ndarray) -> tuple[float, list[Light]]:
    """Ambient level and 1-3 directional lights of random direction, colour temperature and intensity."""
    lights = []
    for _ in range(int(rng.integers(1, 4))):
        src = np.array([*rng.uniform(-3, 3, 2), rng.uniform(1.5, 4.0)])
        if rng.random() < 0.5:  # often roughly from behind the camera, as room lights over a lab bench
            src[:2] = T_base_camera[:2, 3] * rng.uniform(0.5, 1.5) + rng.normal(0, 0.8, 2)
        if np.linalg.norm(src[:2]) < 0.5:  # look_at needs a direction that is not straight down
            src[:2] += 0.5
        warm = rng.uniform(-1, 1)  # -1 cool (blue-ish) .. 1 warm (tungsten)
        color = np.clip([1.0 + 0.12 * warm, 1.0, 1.0 - 0.25 * warm], 0.6, 1.0)
        lights.append(Light(look_at(src, rng.normal(0, 0.3, 3)), tuple(float(c) for c in color),
                            float(rng.uniform(1.0, 4.5))))
    return float(rng.uniform(0.12, 0.45)), lights


def random_room(rng: np.random.Generator, T_base_camera: np.ndarray, clearance_m: float) -> list[Plane]:
    """A floor and two to three walls around robot and camera, with random textures."""
    planes = []
    name, tex = random_texture(rng, image_probability=0.2)
    planes.append(Plane(make_transform(np.eye(3), [0, 0, -0.002]), (14.0, 14.0), tex, name,
                        float(rng.uniform(0.4, 2.0))))
    cam_xy = T_base_camera[:2, 3]
    away = -cam_xy / np.linalg.norm(cam_xy)
    side = np.array([-away[1], away[0]])
    walls = [(away, clearance_m + rng.uniform(0.5, 2.5))]
    for sign in (-1, 1):
        if rng.random() < 0.7:
            walls.append((sign * side, clearance_m + rng.uniform(0.8, 3.0)))
    for normal_in, dist in walls:
        # wall at distance ``dist`` along ``normal_in`` from the base, its face looking back at the base
        n = -np.array([*normal_in, 0.0])
        z_axis = n
        x_axis = np.cross([0, 0, 1.0], z_axis)
        R = np.column_stack([x_axis, np.cross(z_axis, x_axis), z_axis])
        name, tex = random_texture(rng, image_probability=0.4)
        planes.append(Plane(make_transform(R, [*(normal_in * dist), 1.75]), (14.0, 3.5), tex, name,
                            float(rng.uniform(1.0, 3.5))))
    return planes


def random_people(rng: np.random.Generator, T_base_camera: np.ndarray, frames: int, probability: float,
                  reach_m: float) -> list[PersonPath]:
    """People crossing the view during part of the recording: between camera and robot where there is
    room (at least 0.8 m from the camera, clear of the arm's reach), else behind the robot."""
    people = []
    cam_xy = T_base_camera[:2, 3]
    dist = np.linalg.norm(cam_xy)
    toward = cam_xy / dist
    side = np.array([-toward[1], toward[0]])
    for _ in range(2):
        if rng.random() >= probability:
            continue
        front = dist - 0.8 - (0.7 * reach_m + 0.25)
        if front > 0.05:
            mid = toward * (0.7 * reach_m + 0.25 + rng.uniform(0, front))
        else:
            mid = -toward * (reach_m + rng.uniform(0.4, 1.0))
        length = int(rng.integers(max(frames // 4, 2), max(frames // 2, 3) + 1))
        first = int(rng.integers(0, max(frames - length, 1)))
        sign = rng.choice([-1.0, 1.0])
        span = rng.uniform(1.2, 2.2)
        colour = tuple(int(c) for c in rng.integers(25, 230, 3))
        people.append(PersonPath(mid - sign * side * span, mid + sign * side * span, first, first + length,
                                 float(rng.uniform(1.55, 1.9)), colour))
    return people


_PARKED_XY = np.array([50.0, 50.0])  # where hidden objects are put (base frame, m)


class SceneRenderer:
    """The scene of a SceneSpec in a Renderer; objects ``robot``, ``room``, ``person0..``, ``robot2`` and
    optionally ``marker``. ``pose(frame, T_base_geometries)`` poses everything for a frame; ``move_camera``
    first, for a camera that moves (on the hand)."""

    def __init__(self, spec: SceneSpec, camera: CameraIntrinsics, robot: RobotModel,
                 robot2: RobotModel | None = None, marker_meshes: list | None = None, backend: str | None = None):
        self.spec = spec
        self.robot = robot
        self.robot2 = robot2
        self.T_camera_base = invert(spec.T_base_camera)
        r = Renderer(camera, backend=backend, ambient=spec.ambient)
        self.renderer = r
        r.add_object("robot", geometry_meshes(robot.visual, robot.spec.mesh_colors))
        r.add_object("room", [[_textured_plane(p.size_m, p.texture, p.tile_m)] for p in spec.planes])
        r.set_poses("room", [self.T_camera_base @ p.T_base_plane for p in spec.planes])
        self._lights = []
        self.people = [f"person{i}" for i in range(len(spec.people))]
        for name, person in zip(self.people, spec.people):
            r.add_object(name, [person_meshes(person.height_m, person.color_rgb)])
        if spec.second_robot is not None and robot2 is not None:
            r.add_object("robot2", geometry_meshes(robot2.visual, robot2.spec.mesh_colors))
        if marker_meshes is not None:
            r.add_object("marker", [marker_meshes])
        for light in spec.lights:
            self._lights.append(r.add_directional_light(self.T_camera_base @ light.T_base_light, light.color_rgb,
                                                        light.intensity))

    @property
    def objects(self) -> list[str]:
        return list(self.renderer._nodes)

    def move_camera(self, T_camera_base: np.ndarray) -> None:
        """Look from another pose: the room and the lights follow (the objects with ``pose`` and
        ``pose_marker``, called after this)."""
        self.T_camera_base = T_camera_base
        r = self.renderer
        r.set_poses("room", [T_camera_base @ p.T_base_plane for p in self.spec.planes])
        for node, light in zip(self._lights, self.spec.lights):
            r.set_light_pose(node, T_camera_base @ light.T_base_light)

    def pose(self, frame: int, T_base_geometries: np.ndarray, people: bool = True) -> None:
        """Pose the robot (its geometry placements in the base frame), people and the second robot."""
        r = self.renderer
        r.set_poses("robot", self.T_camera_base @ T_base_geometries)
        for name, person in zip(self.people, self.spec.people):
            xy = person.position(frame) if people else None
            r.set_visible(name, xy is not None)
            # every object gets a pose every frame (a fixed one when hidden): pyrender's output then
            # depends on this frame alone, not on which frames were rendered before
            xy = _PARKED_XY if xy is None else xy
            r.set_poses(name, [self.T_camera_base @ make_transform(np.eye(3), [*xy, 0.0])])
        second = self.spec.second_robot
        if second is not None and self.robot2 is not None:
            q2 = second.q[min(frame, len(second.q) - 1)]
            r.set_poses("robot2", self.T_camera_base @ second.T_base_base2 @ self.robot2.fk(q2).T_base_geometries)

    def pose_marker(self, T_base_marker: np.ndarray | None) -> None:
        """Show the marker at ``T_base_marker``, or hide it (None)."""
        if "marker" not in self.renderer._nodes:
            return
        self.renderer.set_visible("marker", T_base_marker is not None)
        T = make_transform(np.eye(3), [*_PARKED_XY, 0.0]) if T_base_marker is None else T_base_marker
        self.renderer.set_poses("marker", [self.T_camera_base @ T])

    def close(self) -> None:
        self.renderer.close()
