"""The keypoint arch's inference pipeline for one image: whole-image stage, crop stage, kinematic lifting.

1. **Stage 1** runs the network on the whole image resized to the input size (the paper's 256x212) with
   that image's intrinsics (``keypoint_model.camera_for_input``). Its mask keeps the components the
   predicted skeleton runs through (``robot_mask.py``).
2. **Stage 2** (``refine``) crops the full-resolution frame around stage 1's robot (its mask and keypoints,
   padded by ``CROP_MARGIN`` and given the input's aspect ratio), resizes the crop to the input size with
   the intrinsics that crop has (``augment.crop_warp``: an exact new pinhole camera) and runs the same
   network on it; training crops the same way (``train.keypoint_augment``'s crop share), so the one network
   serves both stages. Its keypoints, mapped back to full-frame pixels, and its depths replace stage 1's
   (with the config's ``stage_mix``, a share of stage 1's is mixed in: ``mixed_stages``); its mask (mapped
   back the same way) replaces stage 1's inside the crop, and the robot type is the mean of the two stages'
   probabilities. Measured on 150 images of the shipped UR model's validation recordings:
   mask IoU 0.77 -> 0.84 (median over images), type 72 % (stage 1) / 77 % (stage 2) / 79 % (mean); the
   crop sees the thin links at up to a few times stage 1's resolution. With the config's ``test_time_flip``
   each pass is the mean of the image's and its mirror image's outputs (flip.py).
3. **Lifting** with the robot's kinematics (``lifting.py``): with joint readings ``q``, RANSAC PnP against
   FK(q) placed on the network's 3D keypoints by a weighted rigid fit (``MODE_READINGS``; RANSAC PnP
   against FK(q), ``MODE_PNP``, on request); without, joint angles and ``T_camera_base`` fitted to the
   keypoints and depths (``MODE_FIT``), which also gives the joint angles. Where lifting fails or is off, the
   network's own
   back-projected keypoints stand (``MODE_NETWORK``). ``Estimate.mode`` says which produced the figures.

Pixels are full-frame pixels of the image as given (OpenCV convention); 3D is the camera's optical frame (m).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
import torch

from armsight.labeler.camera import CameraIntrinsics, project_points
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import registry_names, robot_spec
from armsight.labeler.transforms import transform_points

from ..data.augment import crop_warp, warp_image, warp_points_px
from ..networks.heatmaps import KeypointOutput
from ..networks.keypoint_model import (
    FIT_DEPTH_WEIGHT,
    KeypointEstimator,
    KeypointNetConfig,
    camera_for_input,
    depths_from_output,
)
from .lifting import (  # noqa: F401 (modes re-exported)
    MODE_FIT,
    MODE_PNP,
    fit_kinematics,
    initial_pose_from_points,
    keypoints_base_m,
    pnp_with_joints,
    points_from_depths,
)

MODE_NETWORK = "network"
MODE_READINGS = "joint readings (rigid fit)"   # FK(q) placed on the network's 3D keypoints (weighted Kabsch)
READINGS_LIFTS = ("rigid", "pnp")
CROP_MARGIN = 0.15         # stage 2's box: the robot's box grown by this share of its size on every side
MIN_DEPTH_M = 0.05         # keypoint depths below this (m) are treated as missing
MIN_CONFIDENCE = 0.5       # keypoints whose in-frame probability is below this are not used for lifting


@dataclass
class StageOutput:
    """One network pass mapped to full-frame pixels: keypoints (K, 2) px, depths (K,) m, in-frame
    probability (K,), mask probability (H, W) at the full image size, type probabilities."""

    keypoints_px: np.ndarray
    depths_m: np.ndarray
    in_frame: np.ndarray
    mask_prob: np.ndarray
    type_probabilities: np.ndarray
    box_px: tuple[int, int, int, int] | None = None     # stage 2: the crop (u0, v0, w, h), full-frame px


@dataclass
class Estimate:
    """The pipeline's answer for one image (``mode``: which step produced joints and base)."""

    robot: str
    type_probabilities: dict[str, float]
    mask_prob: np.ndarray                 # (H, W) at the image's size
    keypoints_px: np.ndarray              # (1 + dof, 2) full-frame px, base first (the network's)
    joints_camera_m: np.ndarray           # (dof, 3)
    base_camera_m: np.ndarray             # (3,)
    mode: str
    network_joints_camera_m: np.ndarray   # the network's own, before lifting
    network_base_camera_m: np.ndarray
    q: np.ndarray | None = None           # joint angles: the readings (PnP) or fitted (kinematic fit)
    T_camera_base: np.ndarray | None = None
    reprojection_rms_px: float | None = None
    stages: int = 1
    crop_box_px: tuple[int, int, int, int] | None = None
    notes: list[str] = field(default_factory=list)


def full_from_input_px(uv_px: np.ndarray, full_size: tuple[int, int], input_size: tuple[int, int]) -> np.ndarray:
    """Pixels of the resized input image -> pixels of the full image (pixel-centre convention)."""
    sx, sy = input_size[0] / full_size[0], input_size[1] / full_size[1]
    return (np.asarray(uv_px, float) + 0.5) / (sx, sy) - 0.5


def crop_box(mask_prob: np.ndarray, keypoints_px: np.ndarray, in_frame: np.ndarray, aspect: float,
             margin: float = CROP_MARGIN) -> tuple[int, int, int, int] | None:
    """(u0, v0, w, h) around the mask (>= 0.5) and the in-frame keypoints, grown by ``margin`` of its size
    per side and widened to ``aspect`` = width / height; None when there is no robot to crop on."""
    vs, us = np.nonzero(mask_prob >= 0.5)
    pts = [np.stack([us, vs], 1).astype(float)] if len(us) else []
    kp = keypoints_px[in_frame >= MIN_CONFIDENCE]
    kp = kp[np.all(np.isfinite(kp), axis=1)]
    if len(kp):
        pts.append(kp)
    if not pts:
        return None
    pts = np.vstack(pts)
    lo, hi = pts.min(0), pts.max(0)
    size = np.maximum(hi - lo, 8.0) * (1 + 2 * margin)
    if size[0] / size[1] < aspect:
        size[0] = size[1] * aspect
    else:
        size[1] = size[0] / aspect
    centre = (lo + hi) / 2
    u0, v0 = np.round(centre - size / 2).astype(int)
    return int(u0), int(v0), int(np.ceil(size[0])), int(np.ceil(size[1]))


def _input_tensor(image_rgb: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(image_rgb.astype(np.float32) / 255.0).permute(2, 0, 1)[None].contiguous()


@torch.no_grad()
def _run(model: KeypointEstimator, image_rgb: np.ndarray, camera_in: CameraIntrinsics, robot_index: int | None
         ) -> tuple[KeypointOutput, np.ndarray, np.ndarray]:
    """Raw outputs, depths (K,) m for ``camera_in`` (the input image's) and the type probabilities."""
    device = next(model.parameters()).device
    out = model.raw(_input_tensor(image_rgb).to(device))
    probs = torch.softmax(out.type_logits[0], 0).cpu().numpy()
    robot = int(probs.argmax()) if robot_index is None else robot_index
    reach = model.config.reach_of_types(torch.tensor([robot], device=device)).to(out.log_gamma.dtype)
    fx = torch.tensor([camera_in.fx], dtype=out.log_gamma.dtype, device=device)
    fy = torch.tensor([camera_in.fy], dtype=out.log_gamma.dtype, device=device)
    depths = depths_from_output(out, fx, fy, reach)[0].cpu().numpy()
    return out, depths, probs


def stage_whole(model: KeypointEstimator, image_rgb: np.ndarray, camera: CameraIntrinsics) -> StageOutput:
    """Stage 1 on the whole image (any size: resized to the input size, intrinsics with it)."""
    cfg = model.config
    size = (cfg.input_width, cfg.input_height)
    h, w = image_rgb.shape[:2]
    small = cv2.resize(image_rgb, size, interpolation=cv2.INTER_AREA) if (w, h) != size else image_rgb
    out, depths, probs = _run(model, small, camera_for_input(camera, size), None)
    kp = full_from_input_px(out.keypoints_px[0].cpu().numpy(), (w, h), size)
    # the components the predicted skeleton runs through (robot_mask.py): a wall or a second robot drops out
    mask = torch.sigmoid(model.robot_mask_logits(out)[0]).cpu().numpy()
    mask_full = cv2.resize(mask, (w, h), interpolation=cv2.INTER_LINEAR) if (w, h) != size else mask
    return StageOutput(kp, depths, torch.sigmoid(out.visibility_logits[0]).cpu().numpy(), mask_full, probs)


def stage_crop(model: KeypointEstimator, image_rgb: np.ndarray, camera: CameraIntrinsics, first: StageOutput
               ) -> StageOutput | None:
    """Stage 2 on a full-resolution crop placed by ``first``; None when there is nothing to crop on."""
    cfg = model.config
    size = (cfg.input_width, cfg.input_height)
    box = crop_box(first.mask_prob, first.keypoints_px, first.in_frame, size[0] / size[1])
    if box is None:
        return None
    cw = crop_warp(camera, box, size)
    crop = warp_image(image_rgb, cw.warp_px, size)
    out, depths, probs = _run(model, crop, cw.camera, int(first.type_probabilities.argmax()))
    back = np.linalg.inv(cw.warp_px)
    kp = warp_points_px(back, out.keypoints_px[0].cpu().numpy())
    crop_mask = torch.sigmoid(model.robot_mask_logits(out)[0]).cpu().numpy()
    return StageOutput(kp, depths, torch.sigmoid(out.visibility_logits[0]).cpu().numpy(),
                       mask_from_crop(crop_mask, back, first.mask_prob, size), probs, box)


def mixed_stages(first: StageOutput, second: StageOutput, share: float) -> StageOutput:
    """The crop stage's output with ``share`` of stage 1's 2D keypoints and depths mixed into its own (the
    config's ``stage_mix``; 0: the crop stage's alone). Both stages' depths are of the same robot type (stage 2
    runs with stage 1's), so they mix as they are. On 300 images of the shipped UR model's validation
    recordings with the test-time flip (tune_inference.py): joint median 15.92 cm (crop stage alone),
    15.39 cm (half of each), 15.86 cm (stage 1 alone): the two stages' errors are partly independent."""
    if share == 0.0:
        return second
    def mix(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        return (1.0 - share) * b + share * a

    return replace(second, keypoints_px=mix(first.keypoints_px, second.keypoints_px),
                   depths_m=mix(first.depths_m, second.depths_m))


def mask_from_crop(crop_prob: np.ndarray, crop_to_full_px: np.ndarray, outside_prob: np.ndarray,
                   size: tuple[int, int]) -> np.ndarray:
    """A crop's mask probability (any grid; resampled to the crop's ``size`` = (width, height)) mapped to the
    full frame by the affine ``crop_to_full_px`` (3x3, crop px -> full px), ``outside_prob`` (H, W) where the
    crop does not reach."""
    crop = np.asarray(crop_prob, np.float32)
    if crop.shape[::-1] != tuple(size):
        crop = cv2.resize(crop, tuple(size), interpolation=cv2.INTER_LINEAR)
    h, w = outside_prob.shape
    # -1 marks the frame outside the crop (probabilities are >= 0)
    full = cv2.warpAffine(crop, np.asarray(crop_to_full_px, float)[:2], (w, h), flags=cv2.INTER_LINEAR,
                          borderMode=cv2.BORDER_CONSTANT, borderValue=-1.0)
    return np.where(full >= 0.0, full, outside_prob).astype(np.float32)


@functools.lru_cache(maxsize=None)
def robot_model(robot: str) -> RobotModel | None:
    """The registry robot's kinematic model (built once per process), None for robots not in the registry."""
    return RobotModel(robot_spec(robot)) if robot in registry_names() else None


@dataclass
class NetworkKeypoints:
    """The network's answer for one image after its stages: the predicted robot (of the model's
    ``robots``), stage 1 (mask, type) and the stage whose keypoints and depths are used."""

    robots: list[str]
    robot: str
    dof: int
    first: StageOutput
    used: StageOutput
    stages: int
    notes: list[str]
    fit_depth_weight: float = FIT_DEPTH_WEIGHT    # the model's weight on its depths in the image-only fit (lift)

    @property
    def mask_prob(self) -> np.ndarray:
        """(H, W) robot mask probability at the image's size: the crop stage's inside its box where it ran,
        stage 1's elsewhere."""
        return self.used.mask_prob

    @property
    def type_probabilities(self) -> np.ndarray:
        """Robot type probabilities (in ``robots``' order): the mean of the stages that ran."""
        if self.used is self.first:
            return self.first.type_probabilities
        return (self.first.type_probabilities + self.used.type_probabilities) / 2.0

    def keypoints(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(keypoints (1 + dof, 2) px, depths (1 + dof,) m, in-frame probability (1 + dof,)) of the robot."""
        n = 1 + self.dof
        depths = self.used.depths_m[:n]
        # a depth the network puts at or behind the camera is no depth: NaN (lifting skips it)
        depths = np.where(depths > MIN_DEPTH_M, depths, np.nan)
        return self.used.keypoints_px[:n], depths, self.used.in_frame[:n]


def as_robot(net: NetworkKeypoints, robot: str, config: KeypointNetConfig) -> NetworkKeypoints:
    """The network's answer for an image known to show ``robot`` (one of the model's robots; joint readings
    come from a known robot). Every depth is linear in the robot's size (``depths_from_output``), so the
    predicted type's depths are rescaled by the ratio of the two reaches instead of running the network again."""
    if robot not in config.robots:
        raise ValueError(f"robot {robot!r} is not one of the model's robots {config.robots}")
    if robot == net.robot:
        return net
    note = (f"the robot is given as {robot} (predicted {net.robot}): depths scaled by "
            f"{config.reach_m[robot] / config.reach_m[net.robot]:.3f}")
    return replace(_sized_as(net, robot, config), notes=[*net.notes, note])


def _sized_as(net: NetworkKeypoints, robot: str, config: KeypointNetConfig) -> NetworkKeypoints:
    """``net`` with its depths rescaled from ``net.robot``'s reach to ``robot``'s, and ``robot`` its robot."""
    ratio = config.reach_m[robot] / config.reach_m[net.robot]
    first = replace(net.first, depths_m=net.first.depths_m * ratio)
    used = first if net.used is net.first else replace(net.used, depths_m=net.used.depths_m * ratio)
    return replace(net, robot=robot, dof=config.dof(robot), first=first, used=used)


def network_keypoints(model: KeypointEstimator, image_rgb: np.ndarray, camera: CameraIntrinsics,
                      refine: bool = True, robot: str | None = None) -> NetworkKeypoints:
    """Stage 1 and, with ``refine``, stage 2 on one image; ``robot``: the robot known to be in the image
    (its size sets the depths, ``as_robot``), else the predicted type's."""
    first = stage_whole(model, image_rgb, camera)
    predicted = model.config.robots[int(first.type_probabilities.argmax())]
    used, stages, notes = first, 1, []
    if refine:
        second = stage_crop(model, image_rgb, camera, first)
        if second is not None:
            used, stages = mixed_stages(first, second, model.config.stage_mix), 2
        else:
            notes.append("no robot found for the crop stage: whole-image keypoints kept")
    net = NetworkKeypoints(list(model.config.robots), predicted, model.config.dof(predicted), first, used, stages,
                           notes, float(model.config.fit_depth_weight))
    both = model.config.robots[int(net.type_probabilities.argmax())]
    if both != predicted:      # the stages together name another type: its reach sets the depths
        net = _sized_as(net, both, model.config)
    return net if robot is None else as_robot(net, robot, model.config)


def lift(net: NetworkKeypoints, camera: CameraIntrinsics, q: np.ndarray | None = None, fit: bool = True,
         readings: str = "rigid", start: Estimate | None = None) -> Estimate:
    """Joints and base of the network's keypoints. With joint readings ``q``: FK(q), placed by ``readings``
    = "rigid" (weighted Kabsch of FK(q) onto the network's back-projected 3D keypoints, weights their
    in-frame probabilities; the default) or "pnp" (RANSAC PnP of the 2D keypoints against FK(q), DREAM's
    way). Without: (``fit``) the kinematic fit of joint angles and pose to the 2D keypoints and depths (the
    depths weighted by ``net.fit_depth_weight``, the model's), from ``start``'s joint angles and pose where it
    has them for the same robot (the previous frame of a video: a warm start), else from the network's 3D
    keypoints. Else,
    or where lifting fails or the robot is not in the registry: the back-projected keypoints.

    Why "rigid" by default: measured on held-out corpus recordings with the CPU-trained model (2D keypoints
    ~25 px off at 512 px), PnP turned 2D error into depth error (joint median 75 cm against the network's
    26 cm) while the rigid fit improved on the network (23 cm): the network's depths carry what PnP lacks.
    With sub-pixel keypoints PnP would win (the issue's table); ``readings="pnp"`` keeps it."""
    if readings not in READINGS_LIFTS:
        raise ValueError(f"readings must be one of {READINGS_LIFTS}, got {readings!r}")
    robot, dof = net.robot, net.dof
    kp, depths, in_frame = net.keypoints()
    points = points_from_depths(camera, kp, depths)
    est = Estimate(robot, {r: float(p) for r, p in zip(net.robots, net.type_probabilities)},
                   net.mask_prob, kp, points[1:], points[0], MODE_NETWORK, points[1:], points[0],
                   stages=net.stages, crop_box_px=net.used.box_px, notes=list(net.notes))
    kin = robot_model(robot)
    if kin is None:
        if q is not None or fit:
            est.notes.append(f"'{robot}' is not a registry robot: no kinematic lifting")
        return est
    if q is not None and np.size(q) != dof:
        est.notes.append(f"the joint readings have {np.size(q)} values, the {robot} has {dof} joints: "
                         "readings not used")
        q = None
    if q is not None and readings == "rigid":
        q = np.asarray(q, float).reshape(dof)
        good = np.all(np.isfinite(points), axis=1)
        if good.sum() < 3:
            est.notes.append("fewer than 3 keypoints with a depth: the joint readings were not used")
            return est
        T = initial_pose_from_points(kin, points, q, np.clip(in_frame, 0.05, 1.0))
        lifted = transform_points(T, keypoints_base_m(kin, q))
        est.joints_camera_m, est.base_camera_m = lifted[1:], lifted[0]
        est.mode, est.q, est.T_camera_base = MODE_READINGS, q, T
        reproj = project_points(camera, lifted) - kp
        est.reprojection_rms_px = float(np.sqrt(np.nanmean(np.sum(reproj ** 2, axis=1))))
        return est
    if q is not None:
        result = pnp_with_joints(kin, np.asarray(q, float).reshape(dof), kp, camera, in_frame,
                                 min_confidence=MIN_CONFIDENCE)
    elif fit:
        # one start (the network's 3D keypoints, Kabsch): four random restarts cost 5x the time for no gain
        warm = start is not None and start.robot == robot and start.q is not None and start.T_camera_base is not None
        result = fit_kinematics(kin, kp, camera, depths_m=depths, confidence=in_frame, min_confidence=MIN_CONFIDENCE,
                                depth_weight=net.fit_depth_weight, restarts=0, max_evaluations=50,
                                init_q=start.q if warm else None,
                                init_T_camera_base=start.T_camera_base if warm else None)
    else:
        return est
    if not result.ok:
        est.notes.append(f"{result.mode} failed ({result.reason}): the network's keypoints kept")
        return est
    est.joints_camera_m, est.base_camera_m = result.joints_camera_m, result.base_camera_m
    est.mode, est.q, est.T_camera_base = result.mode, result.q, result.T_camera_base
    est.reprojection_rms_px = result.reprojection_rms_px
    est.notes += list(result.warnings)
    return est


def estimate(model: KeypointEstimator, image_rgb: np.ndarray, camera: CameraIntrinsics, q: np.ndarray | None = None,
             refine: bool = True, fit: bool = True, readings: str = "rigid", robot: str | None = None) -> Estimate:
    """The whole pipeline on one RGB image (uint8, H x W x 3) taken with ``camera`` (intrinsics of that
    image's size). ``q``: joint readings (radians, registry order), if logged, of ``robot`` when given (the
    robot known to be in the image: its size and kinematics replace the predicted type's), else of the
    predicted robot."""
    return lift(network_keypoints(model, image_rgb, camera, refine, robot), camera, q, fit, readings)


@dataclass
class FixedCameraLift:
    """The images of one fixed camera lifted together: their robot (the type probabilities together), each
    image's network answer and own image-only estimate for that robot, and the shared pose (None where the
    robot is not in the registry)."""

    robot: str
    nets: list[NetworkKeypoints]
    estimates: list[Estimate]
    pose: object | None          # fixed_camera.FixedCameraPose
    model: RobotModel | None


def lift_fixed_camera(nets: list[NetworkKeypoints], estimates: list[Estimate], camera: CameraIntrinsics,
                      config: KeypointNetConfig) -> FixedCameraLift:
    """One robot type and one ``T_camera_base`` for images of one fixed camera (``estimates``: each image's
    own ``lift(..., fit=True)``, the shared fit's starts; fixed_camera.py). Images the vote names another
    robot for are sized as the voted one and lifted again first."""
    from .fixed_camera import FrameObservation, fixed_camera_pose, recording_type

    robot, _ = recording_type([n.type_probabilities for n in nets], list(config.robots))
    nets, estimates = list(nets), list(estimates)
    for k, net in enumerate(nets):
        if net.robot != robot:       # the images' type together: its size sets the depths, its kinematics the fit
            nets[k] = as_robot(net, robot, config)
            estimates[k] = lift(nets[k], camera, None, fit=True)
    kin = robot_model(robot)
    if kin is None:
        return FixedCameraLift(robot, nets, estimates, None, None)
    observations = []
    for k, (net, est) in enumerate(zip(nets, estimates)):
        ok = est.mode == MODE_FIT
        observations.append(FrameObservation(k, *net.keypoints(), est.q if ok else None,
                                             est.T_camera_base if ok else None))
    pose = fixed_camera_pose(kin, observations, camera, depth_weight=nets[0].fit_depth_weight)
    return FixedCameraLift(robot, nets, estimates, pose, kin)
