"""KeypointNet: camera-independent 2D keypoints and scale-free depths, lifted to 3D with given intrinsics.

The network sees pixels only. It predicts what pixels determine, whatever the camera:

- per keypoint (base first, then the joints) a heatmap; its spatial softmax's expectation (soft-argmax, the
  integral regression of Sun et al.) is the keypoint in input-image pixels, OpenCV convention (the centre of
  pixel (u, v) at integer (u, v)); at inference the expectation runs over a window around the peak
  (``keypoint_window_cells``): on held-out images the whole-heatmap one shrank the skeleton towards its centre
  (predicted/true spread 0.82, so PnP put the robot too far away);
- the root (base) depth as a scale-free term ``log_gamma`` with
  ``z_base_m = gamma * sqrt(fx * fy) * reach_m / DEPTH_REF_PX``: gamma is DEPTH_REF_PX over the robot's
  apparent size in pixels (``reach_m * f / z``), a quantity of the image alone;
- per-keypoint depth relative to the base in units of the robot's reach (``(z_k - z_base) / reach_m``), read
  from per-keypoint depth maps at the keypoint (the sum of depth map times softmax); the base's is 0.

``keypoints_3d`` turns them into camera-frame metres with the input image's intrinsics (``camera_for_input``),
so any calibrated camera works. Lens distortion is not modelled here: undistort keypoints outside
(``cv2.undistortPoints`` with ``P=K``) or pass ``undistort`` to ``keypoints_3d``.

Heatmap cell (i, j) at stride s covers input pixels s*j .. s*j + s - 1, so its centre is the input pixel
``(s*j + (s-1)/2, s*i + (s-1)/2)``. The trunk keeps that geometry exactly: the input is zero-padded on the
right and bottom to a multiple of 16, downsampling uses 4x4 stride-2 convolutions with padding 1 (output j
centred on input 2j + 0.5) and upsampling is bilinear x2 with align_corners=False.

Robots with different joint counts share the model: K = 1 + the largest joint count; a robot with fewer
joints uses the first ones (as ``estimator/networks/m18.py``'s ``n_joints``), the rest are padding.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Callable

import torch
from torch import nn
from torch.nn import functional as F

from armsight.labeler.camera import CameraIntrinsics

from .encoders import ENCODERS, PretrainedEncoder
from .encoders import PAD_MULTIPLE as _PRETRAINED_PAD_MULTIPLE
from .flip import flip_averaged
from .heatmaps import KeypointOutput, integral_readout, soft_argmax_2d

# Reference apparent size (px) of the gamma depth term; any constant works, this keeps log_gamma near 0..3.
DEPTH_REF_PX = 100.0
_PAD_MULTIPLE = 16  # the trunk's coarsest stride
_STRIDES = (2, 4, 8)
POOLS = ("robot", "image")
# the image-only kinematic fit's default weight on the network's depths (lifting.fit_kinematics)
FIT_DEPTH_WEIGHT = 0.3


@dataclass
class KeypointNetConfig:
    """Input size (px, pixels 0..1), robots (type classes in output order), their joints and reach (m)."""

    robots: list[str]
    joint_names: dict[str, list[str]]      # robot -> actuated joints (registry order)
    reach_m: dict[str, float]              # robot -> size constant of the relative depths (m)
    input_width: int = 256
    input_height: int = 212
    stride: int = 4                        # heatmap stride (input px per heatmap cell): 2, 4 or 8
    width: int = 16                        # channels of the first layer; later layers are multiples
    norm: str = "group"                    # "group" (per image, as estimator/networks/m18.py) or "batch"
    arch: str = "keypoint"                 # the checkpoint's architecture tag (estimator/networks/m18.py: "m18")
    pool: str = "robot"                    # global head input: "robot" (mask-weighted decoder features and the
                                           # robot's apparent area beside the image mean) or "image" (the mean
                                           # of the coarsest features only: checkpoints before 2026-12-16)
    keypoint_window_cells: int = 2         # at inference, the 2D keypoint is the soft-argmax over the
                                           # (2w+1)^2 cells around the heatmap's peak (0: the whole heatmap,
                                           # which training always uses): the whole-heatmap expectation is
                                           # pulled towards the mass an unsure heatmap spreads elsewhere
    silhouette_min_iou: float = 0.65       # the silhouette step's gate for this model's masks (silhouette.py:
                                           # chosen on its validation recordings by silhouette_gate.py; a
                                           # checkpoint from before it has the UR base model's 0.65)
    mask_threshold: float = 0.5            # a pixel is the robot's where its mask probability is at least this
                                           # (mask_threshold.py: chosen on the validation recordings, since the
                                           # class-weighted mask loss inflates the probabilities; a checkpoint
                                           # from before it, and one not yet tuned, has 0.5)
    test_time_flip: bool = False           # at inference, each output the mean of the image's and its mirror
                                           # image's (flip.py; chosen on the validation recordings by
                                           # tune_inference.py; training never flips this way)
    stage_mix: float = 0.0                 # the pipeline's 2D keypoints and depths: this share of stage 1's,
                                           # the rest the crop stage's (0: the crop stage's alone, as before
                                           # 2026-12-22; pipeline.py, chosen with test_time_flip)
    encoder: str = "small"                 # "small": the trunk written here (width ``width``, ``norm``); "lite0":
                                           # EfficientNet-Lite0 (encoders.py), ImageNet weights loaded by
                                           # training when ``encoder_pretrained``, with an FPN decoder
    encoder_pretrained: bool = True        # a pretrained encoder's start: ImageNet weights (False: random)
    encoder_bn: str = "frozen"             # its BatchNorm: "frozen" (ImageNet statistics) or "batch"
    encoder_frozen_blocks: int = 0         # its stem and first N blocks get no gradient
    decoder_width: int = 0                 # a pretrained encoder's decoder channels (0: 4 * width)
    fit_depth_weight: float = FIT_DEPTH_WEIGHT   # the image-only kinematic fit's weight on the network's depths
                                           # (lifting.fit_kinematics; pipeline.lift): chosen with the flip and
                                           # stage mix (tune_inference.py); a checkpoint from before
                                           # 2026-12-23 has the fit's default, FIT_DEPTH_WEIGHT

    def __post_init__(self) -> None:
        if self.pool not in POOLS:
            raise ValueError(f"pool {self.pool!r} is not one of {POOLS}")
        if self.stride not in _STRIDES:
            raise ValueError(f"stride {self.stride} is not one of {_STRIDES}")
        if self.keypoint_window_cells < 0:
            raise ValueError(f"keypoint_window_cells must be >= 0, got {self.keypoint_window_cells}")
        if not 0.0 <= self.silhouette_min_iou <= 1.0:
            raise ValueError(f"silhouette_min_iou must be in [0, 1], got {self.silhouette_min_iou}")
        if not 0.0 < self.mask_threshold < 1.0:
            raise ValueError(f"mask_threshold must be in (0, 1), got {self.mask_threshold}")
        if not 0.0 <= self.stage_mix <= 1.0:
            raise ValueError(f"stage_mix must be in [0, 1], got {self.stage_mix}")
        if not self.fit_depth_weight >= 0.0:
            raise ValueError(f"fit_depth_weight must be >= 0, got {self.fit_depth_weight}")
        if self.test_time_flip and (self.input_width % self.pad_multiple or self.input_width % self.stride):
            raise ValueError(f"test_time_flip needs an input width that is a multiple of {self.pad_multiple} and of "
                             f"the stride, got {self.input_width}")
        if self.encoder not in ENCODERS:
            raise ValueError(f"encoder {self.encoder!r} is not one of {ENCODERS}")
        if self.encoder_bn not in ("frozen", "batch"):
            raise ValueError(f"encoder_bn {self.encoder_bn!r} is not 'frozen' or 'batch'")
        if self.encoder_frozen_blocks < 0 or self.decoder_width < 0:
            raise ValueError("encoder_frozen_blocks and decoder_width must be >= 0")
        if self.norm not in ("group", "batch"):
            raise ValueError(f"norm {self.norm!r} is not 'group' or 'batch'")
        missing = [r for r in self.robots if r not in self.joint_names or r not in self.reach_m]
        if missing:
            raise ValueError(f"robots {missing} have no joint_names or reach_m entry")

    @property
    def pad_multiple(self) -> int:
        """The input is zero-padded on the right and bottom to a multiple of this (the encoder's coarsest stride)."""
        return _PAD_MULTIPLE if self.encoder == "small" else _PRETRAINED_PAD_MULTIPLE

    @property
    def decoder_channels(self) -> int:
        """Channels of the decoder features the heads read."""
        if self.encoder == "small":
            return 2 * self.width
        return self.decoder_width or 4 * self.width

    @property
    def n_keypoints(self) -> int:
        """Base + the largest joint count."""
        return 1 + max(len(self.joint_names[r]) for r in self.robots)

    @property
    def n_joints(self) -> int:
        """Joint outputs: the largest joint count (as ModelConfig.n_joints)."""
        return self.n_keypoints - 1

    def dof(self, robot: str) -> int:
        return len(self.joint_names[robot])

    @property
    def heatmap_size(self) -> tuple[int, int]:
        """(width, height) of the heatmaps: ceil(input / stride)."""
        return -(-self.input_width // self.stride), -(-self.input_height // self.stride)

    def keypoint_present(self, robot: str) -> torch.Tensor:
        """(K,) bool: True for the robot's base and joints, False for padding."""
        present = torch.zeros(self.n_keypoints, dtype=torch.bool)
        present[: 1 + len(self.joint_names[robot])] = True
        return present

    def reach_of_types(self, type_index: torch.Tensor) -> torch.Tensor:
        """(B,) reach (m) of robot classes ``type_index`` (B,)."""
        table = torch.tensor([self.reach_m[r] for r in self.robots], dtype=torch.float32)
        return table.to(type_index.device)[type_index]

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "KeypointNetConfig":
        """The config of ``to_json``; one saved before ``pool`` existed is the "image" pool it was made with."""
        data = {"pool": "image", **data}
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


# ---------------------------------------------------------------------------------------------- geometry


def camera_for_input(camera: CameraIntrinsics, input_size: tuple[int, int]) -> CameraIntrinsics:
    """The camera as the network sees it, its image resized to ``input_size`` (W, H) px.

    Each axis has its own factor (the resize need not keep the aspect ratio); the pixel-centre convention
    gives c' = (c + 0.5) * factor - 0.5, as ``CameraIntrinsics.scaled``. Distortion is unchanged.
    """
    width, height = input_size
    sx, sy = width / camera.width, height / camera.height
    return CameraIntrinsics(width, height, camera.fx * sx, camera.fy * sy, (camera.cx + 0.5) * sx - 0.5,
                            (camera.cy + 0.5) * sy - 0.5, camera.distortion)


def project(points_camera_m: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """Pinhole projection of (..., N, 3) camera-frame points with (..., 3, 3) intrinsics: (..., N, 2) px."""
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    x, y, z = points_camera_m.unbind(-1)
    return torch.stack([fx * x / z + cx, fy * y / z + cy], dim=-1)


def backproject(uv_px: torch.Tensor, z_m: torch.Tensor, K: torch.Tensor) -> torch.Tensor:
    """(..., N, 3) camera-frame points at depth (..., N) ``z_m`` on the pinhole rays of (..., N, 2) pixels.

    ``uv_px`` must be undistorted (pinhole) pixels of the image ``K`` (..., 3, 3) describes.
    """
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    u, v = uv_px.unbind(-1)
    return torch.stack([(u - cx) / fx * z_m, (v - cy) / fy * z_m, z_m], dim=-1)


def log_gamma_from_depth(z_base_m: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor,
                         reach_m: torch.Tensor | float) -> torch.Tensor:
    """Root depth term: log(z_base * DEPTH_REF_PX / (sqrt(fx fy) * reach)), fx, fy of the input image (px)."""
    return torch.log(z_base_m * DEPTH_REF_PX / (torch.sqrt(fx * fy) * reach_m))


def depth_from_log_gamma(log_gamma: torch.Tensor, fx: torch.Tensor, fy: torch.Tensor,
                         reach_m: torch.Tensor | float) -> torch.Tensor:
    """z_base_m = exp(log_gamma) * sqrt(fx fy) * reach / DEPTH_REF_PX (inverse of log_gamma_from_depth)."""
    return torch.exp(log_gamma) * torch.sqrt(fx * fy) * reach_m / DEPTH_REF_PX


def relative_depth_from_depths(z_m: torch.Tensor, reach_m: torch.Tensor | float) -> torch.Tensor:
    """(B, K) (z_k - z_base) / reach from (B, K) depths (m), base first; reach (B,) or a float."""
    reach = torch.as_tensor(reach_m, dtype=z_m.dtype, device=z_m.device).reshape(-1, 1)
    return (z_m - z_m[:, :1]) / reach


def depths_from_output(out: KeypointOutput, fx: torch.Tensor, fy: torch.Tensor,
                       reach_m: torch.Tensor | float) -> torch.Tensor:
    """(B, K) keypoint depths (m) from the network's scale-free terms; fx, fy (B,) of the input image (px)."""
    reach = torch.as_tensor(reach_m, dtype=out.log_gamma.dtype, device=out.log_gamma.device)
    reach = reach.expand_as(out.log_gamma)
    z_base = depth_from_log_gamma(out.log_gamma, fx, fy, reach)
    return z_base[:, None] + out.relative_depth * reach[:, None]


def keypoints_3d(out: KeypointOutput, K_input: torch.Tensor, reach_m: torch.Tensor | float,
                 undistort: Callable[[torch.Tensor], torch.Tensor] | None = None) -> torch.Tensor:
    """(B, K, 3) camera-frame keypoints (m) for input-image intrinsics (B, 3, 3) (``camera_for_input``).

    ``undistort`` maps (B, K, 2) distorted input pixels to pinhole pixels of the same K_input (none: the
    input image is already undistorted).
    """
    uv = out.keypoints_px if undistort is None else undistort(out.keypoints_px)
    z = depths_from_output(out, K_input[:, 0, 0], K_input[:, 1, 1], reach_m)
    return backproject(uv, z, K_input)


# ---------------------------------------------------------------------------------------------- network

def _norm(c: int, kind: str) -> nn.Module:
    return nn.GroupNorm(min(8, c // 4), c) if kind == "group" else nn.BatchNorm2d(c)


def _conv(c_in: int, c_out: int, norm: str, k: int = 3, stride: int = 1) -> nn.Sequential:
    """Convolution + norm + ReLU; k=4 with stride 2 halves the size keeping cell centres at 2j + 0.5."""
    pad = 1 if k == 4 else k // 2
    return nn.Sequential(nn.Conv2d(c_in, c_out, k, stride, pad, bias=False), _norm(c_out, norm),
                         nn.ReLU(inplace=True))


class _Down(nn.Module):
    """Halve the resolution (4x4 stride 2) then a residual 3x3 convolution."""

    def __init__(self, c_in: int, c_out: int, norm: str):
        super().__init__()
        self.down = _conv(c_in, c_out, norm, k=4, stride=2)
        self.conv = nn.Sequential(nn.Conv2d(c_out, c_out, 3, 1, 1, bias=False), _norm(c_out, norm))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.down(x)
        return F.relu(x + self.conv(x))


class _Up(nn.Module):
    """Bilinear x2 of the coarse features + a 1x1 lateral of the skip, then a 3x3 convolution (FPN style)."""

    def __init__(self, c_coarse: int, c_skip: int, c_out: int, norm: str):
        super().__init__()
        self.reduce = nn.Conv2d(c_coarse, c_out, 1)
        self.lateral = nn.Conv2d(c_skip, c_out, 1)
        self.conv = _conv(c_out, c_out, norm)

    def forward(self, coarse: torch.Tensor, skip: torch.Tensor) -> torch.Tensor:
        up = F.interpolate(self.reduce(coarse), scale_factor=2.0, mode="bilinear", align_corners=False)
        return self.conv(up + self.lateral(skip))


def robot_pool(features: torch.Tensor, mask_logits: torch.Tensor, stride: int
               ) -> tuple[torch.Tensor, torch.Tensor]:
    """((B, C) mean of (B, C, h, w) ``features`` weighted by the (B, 1, h, w) mask's probability, (B, 1) log
    of the mask's area in thousands of input pixels). The mask enters detached: the global terms must not
    bend the segmentation towards what helps them."""
    weight = torch.sigmoid(mask_logits.detach())
    area = weight.sum(dim=(2, 3))                                         # (B, 1) heatmap cells
    pooled = (features * weight).sum(dim=(2, 3)) / (area + 1e-3)
    return pooled, torch.log(area * stride**2 / 1000.0 + 1e-2)


class KeypointNet(nn.Module):
    """Fully convolutional encoder-decoder; input (B, 3, H, W) RGB in 0..1 at the config's input size."""

    def __init__(self, config: KeypointNetConfig):
        super().__init__()
        self.config = config
        w, n, k = config.width, config.norm, config.n_keypoints
        d = config.decoder_channels
        n_up = 4 - int(math.log2(config.stride))                              # /16 -> /stride
        if config.encoder == "small":
            chans = [w, 2 * w, 4 * w, 8 * w]                                   # /2 /4 /8 /16
            self.stem = _conv(3, w, n, k=4, stride=2)
            self.down = nn.ModuleList([_Down(chans[i], chans[i + 1], n) for i in range(3)])
            self.up = nn.ModuleList([_Up(chans[3] if i == 0 else d, chans[2 - i], d, n) for i in range(n_up)])
            n_pooled = chans[3]
        else:
            # the pretrained encoder's features at /2 /4 /8 /16 /32; the decoder (GroupNorm: per image) climbs
            # from /32 to /stride with a skip at each level
            self.encoder = PretrainedEncoder(config.encoder, config.encoder_bn, config.encoder_frozen_blocks)
            chans = list(self.encoder.channels)
            self.up = nn.ModuleList([_Up(chans[4] if i == 0 else d, chans[3 - i], d, "group")
                                     for i in range(n_up + 1)])
            n_pooled = self.encoder.trunk._bn1.weight.shape[0]
        # heads at /stride: heatmaps, relative depth maps, mask
        self.heatmap_head = nn.Conv2d(d, k, 1)
        self.depth_head = nn.Conv2d(d, k, 1)
        self.mask_head = nn.Conv2d(d, 1, 1)
        # global head: robot type, root depth term, per-keypoint visibility. The robot fills a small part of
        # the image: a mean over all of it drowns what tells a UR3 from a UR10 (link proportions) and how far
        # it is (its apparent size), so the "robot" pool adds the decoder features weighted by the predicted
        # mask and the log of the mask's area.
        n_global = n_pooled + (d + 1 if config.pool == "robot" else 0)
        self.global_head = nn.Sequential(nn.Linear(n_global, 64), nn.ReLU(inplace=True),
                                         nn.Linear(64, len(config.robots) + 1 + k))

    def load_pretrained_encoder(self) -> None:
        """Start a pretrained encoder from its packaged ImageNet weights (training's start, not loading)."""
        if self.config.encoder != "small" and self.config.encoder_pretrained:
            self.encoder.load_imagenet()

    def features(self, images: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The part transfer learning freezes: (decoder features before the last up block, that block's
        skip, globally pooled coarsest features)."""
        height, width = images.shape[-2:]
        m = self.config.pad_multiple
        # written without negative floor division / modulo, which ONNX traces as truncation
        pad_h = (m - height % m) % m
        pad_w = (m - width % m) % m
        x = F.pad(images, (0, pad_w, 0, pad_h))          # right/bottom only: pixel coordinates unchanged
        if self.config.encoder == "small":
            feats = [self.stem(x)]
            for down in self.down:
                feats.append(down(feats[-1]))
            pooled = feats[-1].mean(dim=(2, 3))
        else:
            feats, pooled = self.encoder(x)
        y = feats[-1]
        top = len(feats) - 1
        for i, up in enumerate(self.up[:-1]):
            y = up(y, feats[top - 1 - i])
        return y, feats[top - len(self.up)], pooled

    def heads(self, y: torch.Tensor, skip: torch.Tensor, pooled: torch.Tensor) -> KeypointOutput:
        """The part transfer learning trains: the last up block, the heatmap/depth/mask heads, the global head."""
        cfg = self.config
        height, width = cfg.input_height, cfg.input_width
        y = self.up[-1](y, skip)
        h, w = (height + cfg.stride - 1) // cfg.stride, (width + cfg.stride - 1) // cfg.stride
        y = y[..., :h, :w]
        heatmap_logits = self.heatmap_head(y)
        # training: the whole heatmap (its loss terms are built on it); inference: around the peak
        keypoints_px, confidence = soft_argmax_2d(heatmap_logits, cfg.stride,
                                                  0 if self.training else cfg.keypoint_window_cells)
        relative = integral_readout(self.depth_head(y), heatmap_logits)
        relative = torch.cat([torch.zeros_like(relative[:, :1]), relative[:, 1:]], dim=1)  # base: 0
        mask_coarse = self.mask_head(y)
        mask = F.interpolate(mask_coarse, scale_factor=float(cfg.stride), mode="bilinear",
                             align_corners=False)[:, 0, :height, :width]
        if cfg.pool == "robot":
            pooled = torch.cat([pooled, *robot_pool(y, mask_coarse, cfg.stride)], dim=1)
        g = self.global_head(pooled)
        n_types = len(cfg.robots)
        return KeypointOutput(heatmap_logits, keypoints_px, confidence, g[:, n_types + 1:], mask,
                              g[:, :n_types], g[:, n_types], relative)

    def forward(self, images: torch.Tensor) -> KeypointOutput:
        """Outputs for images at the config's input size."""
        return self.heads(*self.features(images))

    def init_log_gamma(self, log_gamma_mean: float) -> None:
        """Start the root depth term at the training set's mean instead of at 0."""
        with torch.no_grad():
            self.global_head[-1].bias[len(self.config.robots)] = log_gamma_mean


# ---------------------------------------------------------------------------------------------- the estimator

def undistort_px(uv_px: torch.Tensor, K: torch.Tensor, distortion: torch.Tensor | None) -> torch.Tensor:
    """(B, N, 2) distorted pixels -> pinhole pixels of the same K (B, 3, 3) with OpenCV's iterative
    undistortion (cv2.undistortPoints, P=K); images whose (B, D) distortion is all zero are returned as they are.
    Not differentiable (evaluation and inference only)."""
    if distortion is None or not bool(torch.any(distortion != 0)):
        return uv_px
    import cv2
    import numpy as np

    out = uv_px.detach().cpu().double().numpy().copy()
    Ks, ds = K.detach().cpu().double().numpy(), distortion.detach().cpu().double().numpy()
    for i in range(out.shape[0]):
        if np.any(ds[i] != 0) and np.all(np.isfinite(out[i])):
            out[i] = cv2.undistortPoints(out[i].reshape(-1, 1, 2), Ks[i], ds[i], P=Ks[i]).reshape(-1, 2)
    return torch.as_tensor(out, dtype=uv_px.dtype, device=uv_px.device)


class KeypointEstimator(nn.Module):
    """KeypointNet behind the estimator's common interface: ``forward(image, K_input, distortion=None)``
    returns (mask logits (B, H, W), joints (B, J, 3) m, base (B, 3) m, type logits), positions in the camera
    frame, so validation, evaluation and prediction treat it as the m18 network. The robot's size constant
    (reach) is the predicted type's. ``net`` is what training optimises (its raw ``KeypointOutput``)."""

    arch = "keypoint"

    def __init__(self, config: KeypointNetConfig):
        super().__init__()
        self.config = config
        self.net = KeypointNet(config)

    def raw(self, image: torch.Tensor) -> KeypointOutput:
        """The network's outputs; in eval mode with the config's ``test_time_flip``, each the mean of the
        image's and its mirror image's (flip.py)."""
        if self.config.test_time_flip and not self.training:
            return flip_averaged(self.net, image, self.config.stride, self.config.keypoint_window_cells)
        return self.net(image)

    def lift(self, out: KeypointOutput, K_input: torch.Tensor, distortion: torch.Tensor | None = None
             ) -> torch.Tensor:
        """(B, K, 3) camera-frame keypoints (m) of raw outputs, reach of the predicted type."""
        reach = self.config.reach_of_types(out.type_logits.argmax(1)).to(out.log_gamma.dtype)
        return keypoints_3d(out, K_input, reach, lambda uv: undistort_px(uv, K_input, distortion))

    def features(self, image: torch.Tensor):
        return self.net.features(image)

    def heads(self, *features: torch.Tensor) -> KeypointOutput:
        return self.net.heads(*features)

    def outputs_of(self, out: KeypointOutput, K_input: torch.Tensor, distortion: torch.Tensor | None = None):
        """The common outputs (mask logits, joints, base, type logits) of raw outputs."""
        points = self.lift(out, K_input, distortion)
        return out.mask_logits, points[:, 1:], points[:, 0], out.type_logits

    def robot_mask_logits(self, out: KeypointOutput) -> torch.Tensor:
        """(B, H, W) mask logits of raw outputs with the components off the predicted type's skeleton
        dropped (robot_mask.py; evaluation and inference: numpy, not traceable, no gradient)."""
        from .robot_mask import robot_mask_logits

        n = torch.tensor([1 + self.config.dof(r) for r in self.config.robots])[out.type_logits.argmax(1).cpu()]
        return robot_mask_logits(out.mask_logits, out.keypoints_px, torch.sigmoid(out.visibility_logits), n)

    def forward(self, image: torch.Tensor, K_input: torch.Tensor, distortion: torch.Tensor | None = None):
        return self.outputs_of(self.raw(image), K_input, distortion)
