"""Pose planning for a calibration capture: joint configurations that keep the target in view, stay within
limits and free of self-collision, and most reduce the predicted uncertainty of the camera pose
(``T_camera_base`` for a fixed camera, ``T_flange_camera`` for a camera on the hand).

Greedy A-optimal design on the same Fisher information the verdict uses (quality.py): from random
candidates in view, repeatedly add the one that most lowers the trace of the camera pose's covariance
(normalised by the targets). Eye-to-hand candidates are random joint values; eye-in-hand ones random views of
the target solved for the joints (synthetic.random_view_configuration). Self-collision: labeler.collision.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..camera import CameraIntrinsics, load_camera
from ..collision import SelfCollision
from ..errors import InputError
from ..kinematics import RobotModel
from ..robots import robot_spec
from ..transforms import invert, look_at, make_transform
from .mount import EYE_IN_HAND, EYE_TO_HAND, MOUNTS, chain_pose, readable_jacobian
from .quality import Targets, normalized_camera_covariance, readable_covariance
from .refine import information_matrix
from .synthetic import EyeInHandScene, Scene, face_normal, marker_view_ok, random_view_configuration, target_centre_m
from .targets import MarkerSpec, load_marker_spec, shipped_spec


@dataclass
class PlanConfig:
    """Options of ``armsight plan-poses``."""

    robot: str
    camera: Path
    calibration: Path | None = None
    marker: str = "aruco"
    count: int = 20
    candidates: int = 3000
    seed: int = 0
    sigma_px: float = 0.5
    max_angle_deg: float = 55.0
    target_translation_mm: float = 1.0
    target_rotation_deg: float = 0.1
    mount: str = EYE_TO_HAND

    def __post_init__(self):
        if self.mount not in MOUNTS:
            raise InputError(f"mount must be one of {', '.join(MOUNTS)}, got '{self.mount}'")


@dataclass
class PlanResult:
    qs: np.ndarray                      # (count, dof) rad, in the order to visit them
    std_translation_mm: list[float]     # predicted, the camera pose (T_camera_base / T_flange_camera), readable axes
    std_rotation_deg: list[float]
    verdict: str
    sigma_px: float


def default_T_camera_base() -> np.ndarray:
    """A camera 1.5 m in front of the robot (base x axis), 1 m high, looking at its working volume."""
    return invert(look_at([1.5, 0.35, 1.0], [0.3, 0.0, 0.35]))


def default_T_flange_marker(spec: MarkerSpec) -> np.ndarray:
    """The marker centred on the flange face, 1 cm out, facing along the flange's z axis."""
    if spec.kind == "aruco":
        return make_transform(np.eye(3), [0.0, 0.0, 0.01])
    w, h = spec.extent_m()
    R = np.diag([1.0, -1.0, -1.0])          # OpenCV's board z points into the board
    return make_transform(R, -R @ np.array([w / 2, h / 2, 0.0]) + [0, 0, 0.01])


def default_T_flange_camera() -> np.ndarray:
    """A camera on the flange, 4 cm off its axis and 5 cm out, looking along the flange's z axis."""
    return make_transform(np.eye(3), [0.04, 0.0, 0.05])


def default_T_base_target(spec: MarkerSpec) -> np.ndarray:
    """The target lying face up on the table 0.5 m in front of the robot (base x axis), centred there."""
    R = np.eye(3) if face_normal(spec)[2] > 0 else np.diag([1.0, -1.0, -1.0])
    return make_transform(R, np.array([0.5, 0.0, 0.0]) - R @ target_centre_m(spec))


def _marker(value: str) -> MarkerSpec:
    if value in ("aruco", "charuco"):
        return shipped_spec(value)
    if Path(value).is_file():
        try:
            return load_marker_spec(value)
        except ValueError as exc:
            raise InputError(str(exc), path=value) from None
    raise InputError(f"$marker must be aruco, charuco or a spec JSON file, got '{value}'")


def select_poses(scene: Scene | EyeInHandScene, Ts: np.ndarray, count: int, sigma_px: float, targets: Targets,
                 acceptable=lambda k: True) -> tuple[list[int], np.ndarray]:
    """Greedy A-optimal choice of ``count`` candidate poses; ``acceptable(k)`` is asked (once) for each pick.

    ``Ts`` are the candidates' flange poses. Returns the chosen indices and their summed information (12, 12)."""
    points = scene.spec.object_points()
    gains = np.array([information_matrix(scene.X, scene.Y, [chain_pose(scene.mount, T)], [points], scene.camera,
                                         sigma_px) for T in Ts])
    prior = np.diag(1.0 / (100 * np.concatenate([targets.scale(), targets.scale()])) ** 2)
    S = np.diag(1.0 / targets.scale())
    W = S @ readable_jacobian(scene.mount, scene.X, scene.Y)[:6, :6]   # normalised, readable camera-pose block
    info, chosen, refused = prior.copy(), [], set()
    while len(chosen) < count:
        covs = np.linalg.inv(info[None] + gains)
        score = np.einsum("ij,njk,ik->n", W, covs[:, :6, :6], W)
        score[list(chosen) + list(refused)] = np.inf
        k = int(np.argmin(score))
        if not np.isfinite(score[k]):
            break
        if acceptable(k):
            chosen.append(k)
            info = info + gains[k]
        else:
            refused.add(k)
    return chosen, info - prior


def visiting_order(qs: np.ndarray) -> list[int]:
    """Nearest-neighbour tour in joint space from the first pose (short robot motions)."""
    left, order = list(range(1, len(qs))), [0]
    while left:
        d = [np.abs(qs[i] - qs[order[-1]]).max() for i in left]
        order.append(left.pop(int(np.argmin(d))))
    return order


def plan_poses(config: PlanConfig, out: str | Path | None = None, progress=None) -> PlanResult:
    """Plan a capture's poses; with ``out``, write them as joints.csv-format CSV (atomically)."""
    model = RobotModel(robot_spec(config.robot))
    try:
        camera: CameraIntrinsics = load_camera(config.camera)
    except (ValueError, json.JSONDecodeError) as exc:
        raise InputError(f"not a camera JSON: {exc}", path=config.camera) from None
    spec = _marker(config.marker)
    scene = _scene(config, model, camera, spec)
    rng = np.random.default_rng(config.seed)
    lo, hi = np.maximum(model.lower_limits, -np.pi), np.minimum(model.upper_limits, np.pi)
    qs, Ts = [], []
    for n in range(50 * config.candidates):
        q = rng.uniform(lo, hi) if scene.mount == EYE_TO_HAND else random_view_configuration(
            scene, rng, config.max_angle_deg, q_range=(lo, hi), seeds=1)
        if q is None:
            continue
        fk = model.fk(q)
        if fk.joints_base_m[1:, 2].min() > 0.02 and marker_view_ok(scene, fk.T_base_flange, config.max_angle_deg):
            qs.append(q)
            Ts.append(fk.T_base_flange)
            if progress:
                progress(len(qs), config.candidates)
            if len(qs) == config.candidates:
                break
    if len(qs) < config.count:
        where = "is the robot in view?" if scene.mount == EYE_TO_HAND else "is the target within reach?"
        raise InputError(f"only {len(qs)} random configurations keep the marker in view of this camera (need "
                         f"{config.count}); check the camera and $calibration ({where})",
                         path=config.calibration or config.camera)
    collision = SelfCollision(model)
    targets = Targets(config.target_translation_mm, config.target_rotation_deg)
    chosen, info = select_poses(scene, np.array(Ts), config.count, config.sigma_px, targets,
                                acceptable=lambda k: not collision.collides(qs[k]))
    if len(chosen) < config.count:
        raise InputError(f"only {len(chosen)} collision-free configurations found; raise $candidates")
    picked = np.array([qs[k] for k in chosen])
    picked = picked[visiting_order(picked)]
    cov = readable_covariance(np.linalg.inv(info), scene.X, scene.Y, scene.mount)
    std = np.sqrt(np.diag(cov))
    worst = np.linalg.eigvalsh(normalized_camera_covariance(info, scene.X, targets, scene.mount)).max()
    result = PlanResult(picked, (std[3:6] * 1000).tolist(), np.degrees(std[0:3]).tolist(),
                        "good" if worst <= 1 else "needs more poses", config.sigma_px)
    if out is not None:
        from ..dataset import atomic_file

        with atomic_file(out) as tmp:
            tmp.write_text("frame," + ",".join(f"q{j}" for j in range(model.dof)) + "\n" + "".join(
                f"{i}," + ",".join(f"{v:.6f}" for v in q) + "\n" for i, q in enumerate(picked)))
    return result


def _scene(config: PlanConfig, model: RobotModel, camera: CameraIntrinsics, spec: MarkerSpec
           ) -> Scene | EyeInHandScene:
    """The planning scene: the rough calibration's transforms (--calibration) or the defaults."""
    calib = None
    if config.calibration is not None:
        from .result import load_calibration

        calib = load_calibration(config.calibration)
        if calib.mount != config.mount:
            raise InputError(f"the calibration is {calib.mount.replace('_', '-')}, the plan "
                             f"{config.mount.replace('_', '-')}", path=config.calibration)
    if config.mount == EYE_IN_HAND:
        T_fc = calib.T_flange_camera if calib is not None else default_T_flange_camera()
        T_bt = calib.T_base_target if calib is not None and calib.T_base_target is not None \
            else default_T_base_target(spec)
        return EyeInHandScene(model, camera, spec, T_fc, T_bt)
    T_cb = calib.T_camera_base if calib is not None else default_T_camera_base()
    T_fm = calib.T_flange_marker if calib is not None and calib.T_flange_marker is not None \
        else default_T_flange_marker(spec)
    return Scene(model, camera, spec, T_cb, T_fm)
