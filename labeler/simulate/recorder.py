"""Simulated recordings with known truth (``armsight simulate``).

One recording, in ``OUT/`` (or ``OUT/recording_NNN/`` for each of several)::

    session/               RGB-D session (docs/formats.md): rgb/, depth/ (uint16 mm), joints.csv, session.json
    calibration_capture/   marker on the flange at 15-40 poses: rgb/, joints.csv, session.json with ``marker``
    truth/mask/            robot pixels the camera sees (people and other objects in front removed)
    truth/full_mask/       the robot's whole silhouette (what it would cover with nothing in front)
    truth.json             T_camera_base, T_flange_marker, scene summary, per frame the labels the labeller
                           should find, per capture frame the marker pose and corner pixels
    calibration_true.json  the true calibration in calibration.json's format

With ``mount`` eye_in_hand the camera rides on the flange (``T_flange_camera``, a bracket off its axis) and the
calibration target lies fixed on the floor within reach (``T_base_target``): the capture is the hand camera's
views of it (drawn as views and solved for the joints), truth.json holds ``T_flange_camera``, ``T_base_target``
and per frame ``T_camera_base``, and calibration_true.json is an eye-in-hand calibration.

Everything is drawn from ``seed`` (and the recording's index): the same seed gives the same files, whatever
the number of worker processes, because each frame's noise comes from its own generator and the renderer
draws and lights in a fixed order (labeler/render.py).
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from ..calibration.mount import EYE_IN_HAND, EYE_TO_HAND, MOUNTS
from ..camera import CameraIntrinsics, preset, project_points
from ..collision import SelfCollision
from ..dataset import atomic_folder, write_image
from ..errors import InputError
from ..kinematics import RobotModel
from ..robots import robot_spec
from ..transforms import invert, look_at, make_transform, matrix_from_rotvec, matrix_from_rpy, transform_points
from . import scene as sc
from .kinect import KinectModel, kinect_color, kinect_depth
from .marker_mesh import marker_geometry
from .trajectory import capture_configurations, first_proposal, hand_view_proposer, joint_trajectory

MARKERS = {
    "aruco": {"kind": "aruco", "dictionary": "DICT_5X5_100", "id": 7, "side_m": 0.10},
    "charuco": {"kind": "charuco", "dictionary": "DICT_5X5_100", "squares_x": 5, "squares_y": 7,
                "square_m": 0.03, "marker_m": 0.022},
}
SECOND_ROBOTS = ("ur3", "ur5", "ur10", "iiwa", "panda")


@dataclass
class SimulateConfig:
    """What to simulate. Ranges are sampled per recording; units in the names."""

    robot: str = "ur5"
    frames: int = 40
    seed: int = 0
    recordings: int = 1
    marker: str = "aruco"
    capture_frames: int | None = None          # None: 15-40, drawn per recording
    capture: bool = True
    camera: CameraIntrinsics | None = None     # None: the Kinect v2 preset
    coverage: tuple[float, float] = (0.06, 0.18)   # robot's share of the image the camera distance aims at
    distance_m: tuple[float, float] = (1.0, 3.0)   # camera to base, hard limits
    occluder_probability: float = 0.5          # per possible person (two) in a recording
    second_robot_probability: float = 0.35
    off_centre_probability: float = 0.25
    kinect: KinectModel | None = field(default_factory=KinectModel)  # None: perfect depth and colour
    workers: int = 1          # rendering processes; 0 renders in this process
    backend: str | None = None
    mount: str = EYE_TO_HAND  # eye_in_hand: the camera on the flange, the calibration target fixed


@dataclass
class RecordingPlan:
    """Everything a worker needs to render a recording's frames (picklable)."""

    robot: str
    camera: CameraIntrinsics
    scene: sc.SceneSpec
    q: np.ndarray                      # (frames, n)
    capture_q: np.ndarray              # (capture frames, n)
    capture_kinds: list[str]
    marker: dict
    T_flange_marker: np.ndarray
    kinect: KinectModel | None
    seed_key: tuple[int, ...]
    backend: str | None
    mount: str = EYE_TO_HAND
    T_flange_camera: np.ndarray | None = None    # eye-in-hand: the camera on the flange
    T_base_target: np.ndarray | None = None      # eye-in-hand: the calibration target, fixed


def _rng(*key: int) -> np.random.Generator:
    return np.random.default_rng([int(k) for k in key])


def flange_clearance_m(model: RobotModel, radius_m: float = 0.08) -> float:
    """How far the links fixed to the flange reach out along its z axis near the axis (m): a target
    mounted on the flange must sit beyond it (the iiwa's last link and the panda's hand stick out)."""
    from ..meshes import geometry_meshes

    fk = model.fk(np.clip(np.zeros(model.dof), model.lower_limits, model.upper_limits), "collision")
    joint = model.model.frames[model.model.getFrameId(model.spec.flange_frame)].parentJoint
    T_flange_base = invert(fk.T_base_flange)
    reach = 0.0
    for g, T, parts in zip(model.collision.geometryObjects, fk.T_base_geometries, geometry_meshes(model.collision)):
        if g.parentJoint != joint:
            continue
        for part in parts:
            v = transform_points(T_flange_base @ T, part.vertices)
            near = np.linalg.norm(v[:, :2], axis=1) < radius_m
            if near.any():
                reach = max(reach, float(v[near, 2].max()))
    return reach


def flange_marker_transform(rng: np.random.Generator, marker: dict, clearance_m: float = 0.0) -> np.ndarray:
    """``T_flange_marker``: the target's printed face looking out along the flange's z, ``clearance_m`` plus
    1.5-3.5 cm out, shifted and turned by a few centimetres and degrees (deliberately asymmetric, as a real
    mount is)."""
    R = matrix_from_rpy(np.deg2rad([rng.uniform(-6, 6), rng.uniform(-6, 6), rng.uniform(-45, 45)]))
    t = np.array([rng.uniform(-0.02, 0.02), rng.uniform(-0.02, 0.02), clearance_m + rng.uniform(0.015, 0.035)])
    if marker["kind"] == "charuco":
        centre = np.array([marker["squares_x"] * marker["square_m"] / 2,
                           marker["squares_y"] * marker["square_m"] / 2, 0.0])
        R = R @ matrix_from_rpy([np.pi, 0.0, 0.0])  # the board's printed face looks along its -z
        t = t - R @ centre
    return make_transform(R, t)


def marker_for_camera(kind: str, camera: CameraIntrinsics, distance_m: float, reach_m: float) -> dict:
    """The target spec, enlarged (as one would print it for a 512x424 camera) so that it spans at least
    ~40 px where the arm can bring it nearest the camera (ArUco), or has 40 px squares at a typical capture
    distance (ChArUco: its markers' bits then span 4 px, what the decoder needs through blur and noise)."""
    marker = dict(MARKERS[kind])
    if kind == "aruco":
        nearest = max(distance_m - 0.7 * reach_m, 0.5)
        marker["side_m"] = max(marker["side_m"], round(40 * nearest / camera.fx, 2))
    else:
        typical = max(distance_m - 0.4 * reach_m, 0.6)
        square = max(marker["square_m"], round(40 * typical / camera.fx, 3))
        marker["marker_m"] = round(square * marker["marker_m"] / marker["square_m"], 4)
        marker["square_m"] = square
    return marker


class _Probe:
    """Cheap depth renders (collision meshes) of the robot and the marker, for planning a recording."""

    def __init__(self, model: RobotModel, camera: CameraIntrinsics, marker_meshes: list | None, backend: str | None):
        from ..meshes import geometry_meshes
        from ..render import Renderer

        self.model = model
        self.renderer = Renderer(camera, backend=backend)
        self.renderer.add_object("robot", geometry_meshes(model.collision))
        if marker_meshes is not None:
            self.renderer.add_object("marker", [marker_meshes])

    def coverage(self, T_camera_base: np.ndarray, q: np.ndarray) -> float:
        """Fraction of the image the robot covers at ``q``."""
        self.renderer.set_poses("robot", T_camera_base @ self.model.fk(q, "collision").T_base_geometries)
        return float(np.count_nonzero(self.renderer.render_depth(["robot"])[1])) / (
            self.renderer.camera.width * self.renderer.camera.height)

    def target_visible(self, T_flange_camera: np.ndarray, T_base_target: np.ndarray, q: np.ndarray) -> float:
        """Fraction of a fixed target's pixels the arm leaves in view of the hand camera at ``q``."""
        fk = self.model.fk(q, "collision")
        T_camera_base = invert(fk.T_base_flange @ T_flange_camera)
        self.renderer.set_poses("robot", T_camera_base @ fk.T_base_geometries)
        self.renderer.set_poses("marker", [T_camera_base @ T_base_target])
        alone = np.count_nonzero(self.renderer.render_depth(["marker"])[1])
        seen = np.count_nonzero(self.renderer.render_depth(["robot", "marker"])[1] == 2)
        return seen / max(alone, 1)

    def marker_visible(self, T_camera_base: np.ndarray, T_flange_marker: np.ndarray, q: np.ndarray) -> float:
        """Fraction of the marker's pixels the arm leaves in view at ``q``."""
        fk = self.model.fk(q, "collision")
        self.renderer.set_poses("robot", T_camera_base @ fk.T_base_geometries)
        self.renderer.set_poses("marker", [T_camera_base @ fk.T_base_flange @ T_flange_marker])
        alone = np.count_nonzero(self.renderer.render_depth(["marker"])[1])
        seen = np.count_nonzero(self.renderer.render_depth(["robot", "marker"])[1] == 2)
        return seen / max(alone, 1)

    def close(self) -> None:
        self.renderer.close()


def place_camera(rng: np.random.Generator, model: RobotModel, camera: CameraIntrinsics, q: np.ndarray,
                 config: SimulateConfig, probe: _Probe) -> tuple[np.ndarray, dict]:
    """``T_base_camera`` whose distance makes the robot cover a coverage drawn from ``config.coverage``
    (measured on collision-mesh renders of a few frames with the camera looking at it), within
    ``config.distance_m``; an off-centre camera is then turned away by a yaw, at that distance."""
    reach = sc.robot_reach_m(model)
    target_cov = rng.uniform(*config.coverage)
    azimuth = rng.uniform(-np.pi, np.pi)
    elevation = rng.uniform(np.deg2rad(5), np.deg2rad(50))
    look = np.array([0.0, 0.0, 0.45 * reach]) + rng.normal(0, 0.04 * reach, 3)
    off = rng.random() < config.off_centre_probability
    yaw = rng.choice([-1, 1]) * rng.uniform(0.22, 0.32) * camera.width / camera.fx if off else 0.0
    direction = np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth),
                          np.sin(elevation)])

    def pose(d: float, turn: float) -> np.ndarray:
        eye = direction * d
        eye[2] = max(eye[2], 0.25)
        T = look_at(eye, look)
        return T @ make_transform(matrix_from_rpy([0.0, turn, 0.0]), np.zeros(3))

    sample = q[np.linspace(0, len(q) - 1, min(len(q), 6)).astype(int)]
    d = 2.0
    for _ in range(3):
        # the coverage the robot would have centred: measured off centre, the part out of frame would read as
        # "too small" and pull the camera closer, pushing more of the robot out of frame
        T_camera_base = invert(pose(d, 0.0))
        measured = float(np.mean([probe.coverage(T_camera_base, qi) for qi in sample]))
        # whole millimetres: a one-pixel difference in the coverage render must not move the camera
        d_new = round(float(np.clip(d * np.sqrt(max(measured, 1e-4) / target_cov), *config.distance_m)), 3)
        if abs(d_new - d) < 0.01:
            break
        d = d_new
    T = pose(d, yaw)
    return T, {"distance_m": float(np.linalg.norm(T[:3, 3])), "height_m": float(T[2, 3]),
               "target_coverage": float(target_cov), "off_centre": bool(off)}


def plan_recording(config: SimulateConfig, index: int) -> RecordingPlan:
    """Draw one recording's scene, trajectory, marker mount and capture poses."""
    rng = _rng(config.seed, index, 0)
    spec = robot_spec(config.robot)
    model = RobotModel(spec)
    checker = SelfCollision(model)
    camera = config.camera or preset("kinect_v2")
    if config.mount == EYE_IN_HAND:
        return _plan_hand_recording(rng, config, model, checker, camera, index)
    q = joint_trajectory(rng, model, checker, config.frames)
    probe = _Probe(model, camera, None, config.backend)
    try:
        T_base_camera, cam_summary = place_camera(rng, model, camera, q, config, probe)
        marker = marker_for_camera(config.marker, camera, cam_summary["distance_m"], sc.robot_reach_m(model))
        geom = marker_geometry(marker)
        probe.renderer.add_object("marker", [geom.meshes])
        plan = _plan_scene(rng, config, model, checker, camera, q, T_base_camera, cam_summary, marker, geom,
                           probe, index)
    finally:
        probe.close()
    return plan


def _plan_scene(rng, config, model, checker, camera, q, T_base_camera, cam_summary, marker, geom, probe,
                index) -> RecordingPlan:
    """The rest of a recording once the camera is placed: second robot, room, lights, people, capture."""
    reach = sc.robot_reach_m(model)

    second = None
    clearance = reach + 0.6
    if rng.random() < config.second_robot_probability:
        name2 = SECOND_ROBOTS[int(rng.integers(len(SECOND_ROBOTS)))]
        model2 = RobotModel(robot_spec(name2))
        reach2 = sc.robot_reach_m(model2)
        away = -T_base_camera[:2, 3] / np.linalg.norm(T_base_camera[:2, 3])
        side = np.array([-away[1], away[0]])
        xy = away * (reach + reach2 + rng.uniform(0.5, 1.2)) + side * rng.uniform(-1.0, 1.0) * (reach + reach2)
        T_base_base2 = make_transform(matrix_from_rpy([0, 0, rng.uniform(-np.pi, np.pi)]), [*xy, 0.0])
        q2 = joint_trajectory(rng, model2, SelfCollision(model2), config.frames)
        second = sc.SecondRobot(name2, T_base_base2, q2)
        clearance = float(np.linalg.norm(xy)) + reach2 + 0.5
    ambient, lights = sc.random_lights(rng, T_base_camera)
    planes = sc.random_room(rng, T_base_camera, clearance)
    people = sc.random_people(rng, T_base_camera, config.frames, config.occluder_probability, reach)

    T_flange_marker = flange_marker_transform(rng, marker, flange_clearance_m(model))
    capture_q, kinds = np.zeros((0, model.dof)), []
    if config.capture:
        T_camera_base = invert(T_base_camera)
        count = config.capture_frames or int(rng.integers(15, 41))
        poor = max(1, int(round(0.12 * count))) if count >= 5 else 0
        dist = float(np.linalg.norm(T_base_camera[:3, 3]))
        capture_q, kinds = capture_configurations(
            rng, model, checker, camera, lambda qi: T_camera_base @ model.fk(qi).T_base_flange @ T_flange_marker,
            geom.corners_marker, geom.front_normal_marker, count, poor, max_distance_m=max(1.2, 0.8 * dist + 0.3),
            visible_fraction=lambda qi: probe.marker_visible(T_camera_base, T_flange_marker, qi))
    summary = {**cam_summary, "ambient": ambient, "lights": len(lights),
               "backgrounds": [p.texture_name for p in planes], "people": len(people),
               "second_robot": second.name if second else None}
    scene = sc.SceneSpec(T_base_camera, ambient, lights, planes, people, second, summary)
    return RecordingPlan(config.robot, camera, scene, q, capture_q, kinds, marker, T_flange_marker, config.kinect,
                         (config.seed, index), config.backend)


def hand_camera_transform(rng: np.random.Generator, clearance_m: float = 0.0) -> np.ndarray:
    """``T_flange_camera``: the camera on a bracket 4-8 cm off the flange's axis, ``clearance_m`` plus 2-5 cm
    out, its optical axis tilted 5-25 deg from the flange's z axis, at any roll about it."""
    offset, azimuth = rng.uniform(0.04, 0.08), rng.uniform(-np.pi, np.pi)
    t = np.array([offset * np.cos(azimuth), offset * np.sin(azimuth), clearance_m + rng.uniform(0.02, 0.05)])
    axis_angle = rng.uniform(-np.pi, np.pi)
    tilt = np.array([np.cos(axis_angle), np.sin(axis_angle), 0.0]) * np.radians(rng.uniform(5, 25))
    return make_transform(matrix_from_rotvec(tilt) @ matrix_from_rpy([0.0, 0.0, rng.uniform(-np.pi, np.pi)]), t)


def floor_target_transform(rng: np.random.Generator, marker: dict, reach_m: float) -> np.ndarray:
    """``T_base_target``: the target lying face up on the floor, 35-55 % of the reach from the base, turned
    at random (its centre there)."""
    radius, azimuth = rng.uniform(0.35, 0.55) * reach_m, rng.uniform(-np.pi, np.pi)
    R = matrix_from_rpy([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    centre = np.zeros(3)
    if marker["kind"] == "charuco":
        R = R @ matrix_from_rpy([np.pi, 0.0, 0.0])  # the board's printed face looks along its -z
        centre = np.array([marker["squares_x"] * marker["square_m"] / 2,
                           marker["squares_y"] * marker["square_m"] / 2, 0.0])
    position = np.array([radius * np.cos(azimuth), radius * np.sin(azimuth), 0.004])   # above the floor plane
    return make_transform(R, position - R @ centre)


def hand_view_distances_m(geom, camera: CameraIntrinsics) -> tuple[float, float]:
    """Camera-to-target distances for a hand camera's capture: the target's diagonal fills at most 80 % of
    the image's smaller side at the near end; 0.3 m and 0.3 m further at least."""
    corners = geom.corners_marker
    diagonal = float(np.linalg.norm(corners.max(0) - corners.min(0))) * 1.15      # with the quiet zone
    near = max(0.3, diagonal * max(camera.fx, camera.fy) / (0.8 * min(camera.width, camera.height)))
    return near, max(near + 0.3, 0.7)


def _plan_hand_recording(rng, config: SimulateConfig, model: RobotModel, checker: SelfCollision,
                         camera: CameraIntrinsics, index: int) -> RecordingPlan:
    """An eye-in-hand recording: the camera on the flange, the calibration target fixed on the floor; the
    recording moves between views of the work area between the robot's base and the target (where the hand
    camera sees the arm's lower links now and then)."""
    reach = sc.robot_reach_m(model)
    T_flange_camera = hand_camera_transform(rng, flange_clearance_m(model))
    marker = marker_for_camera(config.marker, camera, 0.8, reach)
    geom = marker_geometry(marker)
    T_base_target = floor_target_transform(rng, marker, reach)
    work_centre = np.array([*(0.5 * T_base_target[:2, 3]), 0.05])
    work = hand_view_proposer(rng, model, checker, T_flange_camera, work_centre, np.array([0.0, 0.0, 1.0]),
                              (0.5, 1.2), 60.0, poor_share=0.0, aim_spread_m=0.15)
    q = joint_trajectory(rng, model, checker, config.frames, waypoint=lambda: first_proposal(work))
    eyes = np.array([(model.fk(qi).T_base_flange @ T_flange_camera)[:3, 3] for qi in q])
    mean_xy = eyes[:, :2].mean(0)
    heading = mean_xy / np.linalg.norm(mean_xy) if np.linalg.norm(mean_xy) > 1e-3 else np.array([1.0, 0.0])
    # room, lights and people are placed as for a camera 1.5 m out where the hand camera mostly is
    T_nominal = make_transform(np.eye(3), [*(1.5 * heading), 1.0])
    ambient, lights = sc.random_lights(rng, T_nominal)
    planes = sc.random_room(rng, T_nominal, reach + 0.6)
    people = sc.random_people(rng, T_nominal, config.frames, config.occluder_probability, reach)
    capture_q, kinds = np.zeros((0, model.dof)), []
    if config.capture:
        count = config.capture_frames or int(rng.integers(15, 41))
        poor = max(1, int(round(0.12 * count))) if count >= 5 else 0
        near, far = hand_view_distances_m(geom, camera)
        centre = transform_points(T_base_target, geom.corners_marker.mean(0))[0]
        normal = T_base_target[:3, :3] @ geom.front_normal_marker
        probe = _Probe(model, camera, geom.meshes, config.backend)
        try:
            capture_q, kinds = capture_configurations(
                rng, model, checker, camera,
                lambda qi: invert(model.fk(qi).T_base_flange @ T_flange_camera) @ T_base_target,
                geom.corners_marker, geom.front_normal_marker, count, poor,
                max_distance_m=far * 1.05,
                visible_fraction=lambda qi: probe.target_visible(T_flange_camera, T_base_target, qi),
                propose=hand_view_proposer(rng, model, checker, T_flange_camera, centre, normal, (near, far), 50.0))
        finally:
            probe.close()
    summary = {"mount": EYE_IN_HAND, "distance_m": float(np.linalg.norm(eyes, axis=1).mean()),
               "height_m": float(eyes[:, 2].mean()), "ambient": ambient, "lights": len(lights),
               "backgrounds": [p.texture_name for p in planes], "people": len(people), "second_robot": None}
    scene = sc.SceneSpec(T_nominal, ambient, lights, planes, people, None, summary)
    return RecordingPlan(config.robot, camera, scene, q, capture_q, kinds, marker, None, config.kinect,
                         (config.seed, index), config.backend, EYE_IN_HAND, T_flange_camera, T_base_target)


def r_supersample(renderer) -> float:
    """How much larger the renderer's virtual pinhole image is than the real one."""
    return max(renderer.virtual.pinhole.fx / renderer.camera.fx, 1.0)


class _FrameRenderer:
    """A worker's scene: renders recording and capture frames of one plan and writes their images."""

    def __init__(self, plan: RecordingPlan, root: Path):
        self.plan = plan
        self.root = root
        self.model = RobotModel(robot_spec(plan.robot))
        second = plan.scene.second_robot
        self.model2 = RobotModel(robot_spec(second.name)) if second else None
        self.marker = marker_geometry(plan.marker)
        self.scene = sc.SceneRenderer(plan.scene, plan.camera, self.model, self.model2, self.marker.meshes,
                                      backend=plan.backend)
        self.objects = self.scene.objects
        self.T_camera_base = invert(plan.scene.T_base_camera)
        self.color_scale = 1.0 / r_supersample(self.scene.renderer)

    def _follow_flange(self, T_base_flange: np.ndarray) -> None:
        """A hand camera moves with the flange (a fixed camera stays where it is)."""
        if self.plan.mount == EYE_IN_HAND:
            self.T_camera_base = invert(T_base_flange @ self.plan.T_flange_camera)
            self.scene.move_camera(self.T_camera_base)

    def _sensor(self, color: np.ndarray, depth: np.ndarray, rng: np.random.Generator):
        k = self.plan.kinect
        if k is None:
            return color, np.round(depth * 1000).astype(np.uint16)
        grey = cv2.cvtColor(color, cv2.COLOR_RGB2GRAY).astype(np.float32)
        albedo = grey / max(float(np.percentile(grey, 99)), 1.0)
        return kinect_color(color, k, rng), kinect_depth(depth, albedo, self.plan.camera, k, rng)

    def frame(self, i: int) -> dict:
        plan, r = self.plan, self.scene.renderer
        rng = _rng(*plan.seed_key, 1, i)
        fk = self.model.fk(plan.q[i])
        self._follow_flange(fk.T_base_flange)
        self.scene.pose(i, fk.T_base_geometries)
        self.scene.pose_marker(None)
        depth, index = r.render_depth([o for o in self.objects if o != "marker"])
        _, full_index = r.render_depth(["robot"])
        color, _ = r.render_color(scale=self.color_scale)
        full = full_index == 1
        # silhouette pixels resampled next to another object can differ by one pixel between the passes
        visible = (index == 1) & full
        rgb, depth_mm = self._sensor(color, depth, rng)
        name = f"{i:06d}.png"
        write_image(self.root / "session" / "rgb" / name, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        write_image(self.root / "session" / "depth" / name, depth_mm)
        write_image(self.root / "truth" / "mask" / name, visible.astype(np.uint8) * 255)
        write_image(self.root / "truth" / "full_mask" / name, full.astype(np.uint8) * 255)
        joints_cam = transform_points(self.T_camera_base, fk.joints_base_m)
        n_full = int(full.sum())
        moving = {"T_camera_base": self.T_camera_base.tolist()} if plan.mount == EYE_IN_HAND else {}
        return {"frame": i, "mask": f"truth/mask/{name}", "full_mask": f"truth/full_mask/{name}", **moving,
                "q": plan.q[i].tolist(), "joints_camera_m": joints_cam.tolist(),
                "base_camera_m": self.T_camera_base[:3, 3].tolist(),
                "joints_px": project_points(plan.camera, joints_cam).tolist(),
                "T_camera_flange": (self.T_camera_base @ fk.T_base_flange).tolist(),
                "coverage": n_full / full.size, "occluded_fraction": 1 - int(visible.sum()) / max(n_full, 1)}

    def capture_frame(self, j: int) -> dict:
        plan, r = self.plan, self.scene.renderer
        rng = _rng(*plan.seed_key, 2, j)
        q = plan.capture_q[j]
        fk = self.model.fk(q)
        self._follow_flange(fk.T_base_flange)
        T_base_marker = plan.T_base_target if plan.mount == EYE_IN_HAND else fk.T_base_flange @ plan.T_flange_marker
        self.scene.pose(0, fk.T_base_geometries, people=False)
        self.scene.pose_marker(T_base_marker)
        marker_idx = self.objects.index("marker") + 1
        _, index = r.render_depth(self.objects)
        _, alone = r.render_depth(["marker"])
        color, _ = r.render_color(scale=self.color_scale)
        rgb, _ = self._sensor(color, np.zeros(color.shape[:2], np.float32), rng)
        name = f"{j:06d}.png"
        write_image(self.root / "calibration_capture" / "rgb" / name, cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        T_camera_marker = self.T_camera_base @ T_base_marker
        corners = transform_points(T_camera_marker, self.marker.corners_marker)
        n_cam = T_camera_marker[:3, :3] @ self.marker.front_normal_marker
        to_cam = -T_camera_marker[:3, 3] / np.linalg.norm(T_camera_marker[:3, 3])
        return {"frame": j, "q": q.tolist(), "pose_kind": plan.capture_kinds[j],
                "T_camera_marker": T_camera_marker.tolist(),
                "corners_px": project_points(plan.camera, corners).tolist(),
                "visible_fraction": int((index == marker_idx).sum()) / max(int((alone > 0).sum()), 1),
                "facing_angle_deg": float(np.degrees(np.arccos(np.clip(n_cam @ to_cam, -1, 1)))),
                "marker_distance_m": float(np.linalg.norm(T_camera_marker[:3, 3]))}

    def close(self) -> None:
        self.scene.close()


_worker: _FrameRenderer | None = None


def _single_threaded_gl() -> None:
    """Worker initialiser: one llvmpipe thread per process (the processes already use every core)."""
    import os

    os.environ["LP_NUM_THREADS"] = "1"


def _render_job(plan: RecordingPlan, root: str, kind: str, indices: list[int]) -> list[dict]:
    global _worker
    if _worker is None or _worker.plan.seed_key != plan.seed_key:
        if _worker is not None:
            _worker.close()
        _worker = _FrameRenderer(plan, Path(root))
    fn = _worker.frame if kind == "frame" else _worker.capture_frame
    return [fn(i) for i in indices]


def _jobs(plan: RecordingPlan, chunk: int = 8) -> list[tuple[str, list[int]]]:
    jobs = [("frame", list(range(s, min(s + chunk, len(plan.q))))) for s in range(0, len(plan.q), chunk)]
    return jobs + [("capture", list(range(s, min(s + chunk, len(plan.capture_q)))))
                   for s in range(0, len(plan.capture_q), chunk)]


def render_recording(plan: RecordingPlan, root: Path, pool=None, progress=None) -> tuple[list, list]:
    """Render all frames of ``plan`` into ``root`` (folders must exist); returns (frame truths, capture truths).

    With ``pool`` (a ProcessPoolExecutor made by ``simulation_pool``) frames render in its processes;
    without, in this process. Either way the files are the same.
    """
    jobs = _jobs(plan)
    total = len(plan.q) + len(plan.capture_q)
    results: list[list[dict]] = []
    done = 0
    if pool is None:
        renderer = _FrameRenderer(plan, root)
        try:
            for kind, idx in jobs:
                fn = renderer.frame if kind == "frame" else renderer.capture_frame
                results.append([fn(i) for i in idx])
                done += len(idx)
                if progress:
                    progress(done, total)
        finally:
            renderer.close()
    else:
        futures = [pool.submit(_render_job, plan, str(root), kind, idx) for kind, idx in jobs]
        for (kind, idx), fut in zip(jobs, futures):
            results.append(fut.result())
            done += len(idx)
            if progress:
                progress(done, total)
    frames = [t for (kind, _), res in zip(jobs, results) if kind == "frame" for t in res]
    captures = [t for (kind, _), res in zip(jobs, results) if kind == "capture" for t in res]
    return frames, captures


def simulation_pool(workers: int) -> ProcessPoolExecutor:
    """Spawned rendering processes (single-threaded llvmpipe each when there are several)."""
    import multiprocessing as mp

    return ProcessPoolExecutor(max(workers, 1), mp_context=mp.get_context("spawn"),
                               initializer=_single_threaded_gl if workers > 1 else None)


def _joints_csv(q: np.ndarray, stamps: np.ndarray | None = None) -> str:
    head = "frame," + ("stamp," if stamps is not None else "") + ",".join(f"q{j}" for j in range(q.shape[1]))
    rows = [f"{i}," + (f"{stamps[i]:.6f}," if stamps is not None else "") + ",".join(f"{v:.9f}" for v in qi)
            for i, qi in enumerate(q)]
    return head + "\n" + "\n".join(rows) + "\n"


def _write_json(path: Path, obj) -> None:
    path.write_text(json.dumps(obj, indent=1) + "\n")


def write_recording(plan: RecordingPlan, root: Path, pool=None, progress=None) -> dict:
    """Render and write one recording into ``root`` (an empty folder); returns its summary."""
    for sub in ("session/rgb", "session/depth", "truth/mask", "truth/full_mask"):
        (root / sub).mkdir(parents=True)
    if len(plan.capture_q):
        (root / "calibration_capture" / "rgb").mkdir(parents=True)
    t0 = time.perf_counter()
    frames, captures = render_recording(plan, root, pool, progress)
    seconds = time.perf_counter() - t0
    cam = plan.camera.to_json()
    stamps = np.arange(len(plan.q)) / 30.0
    (root / "session" / "joints.csv").write_text(_joints_csv(plan.q, stamps))
    _write_json(root / "session" / "session.json",
                {"robot": plan.robot, "camera": cam, "depth_unit_m": 0.001, "simulated": True})
    if len(plan.capture_q):
        (root / "calibration_capture" / "joints.csv").write_text(_joints_csv(plan.capture_q))
        mount = {"mount": EYE_IN_HAND} if plan.mount == EYE_IN_HAND else {}
        _write_json(root / "calibration_capture" / "session.json",
                    {"robot": plan.robot, "camera": cam, "marker": plan.marker, **mount, "simulated": True})
    cover = np.array([f["coverage"] for f in frames])
    summary = {**plan.scene.summary, "coverage_mean": float(cover.mean()), "coverage_min": float(cover.min()),
               "coverage_max": float(cover.max()),
               "frames_occluded": int(sum(f["occluded_fraction"] > 0.01 for f in frames)),
               "capture_frames": len(captures)}
    if plan.mount == EYE_IN_HAND:
        true = {"mount": EYE_IN_HAND, "T_flange_camera": plan.T_flange_camera.tolist(),
                "T_base_target": plan.T_base_target.tolist()}
    else:
        true = {"T_camera_base": invert(plan.scene.T_base_camera).tolist(),
                "T_flange_marker": plan.T_flange_marker.tolist()}
    _write_json(root / "truth.json", {
        "robot": plan.robot, "seed": list(plan.seed_key), "camera": cam, **true, "marker": plan.marker,
        "kinect_model": asdict(plan.kinect) if plan.kinect else None, "scene": summary,
        "frames": frames, "calibration_capture": captures})
    _write_json(root / "calibration_true.json", {**true, "verdict": "good", "source": "simulation truth"})
    return {**summary, "render_seconds": seconds}  # timing only in the return value: files stay seed-exact


def simulate(config: SimulateConfig, out: Path, overwrite: bool = False, progress=None) -> list[dict]:
    """Write ``config.recordings`` recordings into ``out`` (atomically); returns their summaries.

    One recording goes straight into ``out``; several into ``out/recording_NNN`` with ``out/recordings.json``.
    ``progress(done, total)`` counts rendered frames (recording + capture) over all recordings.
    """
    if config.marker not in MARKERS:
        raise InputError(f"$marker must be one of {', '.join(MARKERS)}, got '{config.marker}'")
    if config.mount not in MOUNTS:
        raise InputError(f"mount must be one of {', '.join(MOUNTS)}, got '{config.mount}'")
    robot_spec(config.robot)
    summaries = []
    with atomic_folder(Path(out), overwrite=overwrite) as tmp:
        done = 0
        for k in range(config.recordings):
            root = tmp if config.recordings == 1 else tmp / f"recording_{k:03d}"
            root.mkdir(exist_ok=True)
            # fresh processes per recording: closing a pyrender EGL context terminates the process's EGL
            # display, so a process must not plan one recording while it still renders another
            pool = simulation_pool(config.workers) if config.workers > 0 else None
            try:
                plan = plan_recording(config, k) if pool is None else pool.submit(plan_recording, config, k).result()
                n = len(plan.q) + len(plan.capture_q)
                total = done + n + (config.recordings - k - 1) * n
                report = (lambda d, t, base=done, total=total: progress(base + d, total)) if progress else None
                summaries.append(write_recording(plan, root, pool, report))
            finally:
                if pool is not None:
                    pool.shutdown(cancel_futures=True)
            done += n
        if config.recordings > 1:
            _write_json(tmp / "recordings.json", {
                "robot": config.robot, "seed": config.seed,
                "recordings": [{"path": f"recording_{k:03d}", **{a: b for a, b in s.items() if a != "render_seconds"}}
                               for k, s in enumerate(summaries)]})
    return summaries


def simulate_session(config: SimulateConfig, out: Path, overwrite: bool = False, progress=None) -> Path:
    """One recording into ``out`` (``out/session``, ``out/truth.json``, ...); returns ``out``."""
    simulate(replace(config, recordings=1), out, overwrite=overwrite, progress=progress)
    return out
