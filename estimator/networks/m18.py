"""MultiObjectiveNet: one colour image in; robot mask, robot type, base and joint positions out.

The shape follows the paper (CNN STRUCTURE AND CONFIGURATION): shared convolutional layers, then a
convolutional mask branch that upsamples to the input size, and fully-connected branches for the joints
(N_joints x 3), the base (3) and the robot type (one class per robot). Positions are in the camera frame (m).

The forward pass is split at the transfer boundary: ``features`` runs every layer that transfer learning
freezes and returns the inputs of the trainable part; ``heads`` runs the trainable part (the last two mask
convolutions and the fully-connected branches). ``forward = heads(features(x))``, so a cache of
``features`` trains the heads exactly as the full network would.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

# The paper's input (half of the Kinect v2's 512x424) and the CPU default used here (a quarter).
PAPER_INPUT_SIZE = (256, 212)
CPU_INPUT_SIZE = (128, 106)

# Parameter-name prefixes of the layers transfer learning trains (the rest is frozen).
TRAINABLE_IN_TRANSFER = ("mask_conv3.", "mask_conv4.", "joints_fc.", "base_fc.", "type_fc.")


@dataclass
class ModelConfig:
    """What the network predicts and at which input size (width x height px, pixel values 0..1)."""

    robots: list[str]                       # type classes, in output order
    joint_names: dict[str, list[str]]       # robot -> actuated joints (registry order)
    input_width: int = CPU_INPUT_SIZE[0]
    input_height: int = CPU_INPUT_SIZE[1]
    width: int = 16                         # channels of the first layer; later layers are multiples
    arch: str = "m18"                       # the checkpoint's architecture tag (keypoint_model.py: "keypoint")

    @property
    def n_joints(self) -> int:
        """Joint outputs: the largest joint count; robots with fewer joints use the first ones."""
        return max(len(self.joint_names[r]) for r in self.robots)

    def dof(self, robot: str) -> int:
        return len(self.joint_names[robot])

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "ModelConfig":
        return cls(**{k: data[k] for k in cls.__dataclass_fields__ if k in data})


@dataclass
class Prediction:
    """Network outputs for a batch: mask logits (B, H, W), joints (B, J, 3) m, base (B, 3) m, type logits."""

    mask_logits: torch.Tensor
    joints_camera_m: torch.Tensor
    base_camera_m: torch.Tensor
    type_logits: torch.Tensor
    extra: dict = field(default_factory=dict)


def _conv(c_in: int, c_out: int, k: int = 3, stride: int = 1, norm: bool = True) -> nn.Sequential:
    """Convolution + GroupNorm + ReLU (GroupNorm is per image, so data-parallel and cached runs agree)."""
    layers: list[nn.Module] = [nn.Conv2d(c_in, c_out, k, stride, padding=k // 2, bias=not norm)]
    if norm:
        layers.append(nn.GroupNorm(min(8, c_out // 4), c_out))
    layers.append(nn.ReLU(inplace=True))
    return nn.Sequential(*layers)


def _stage_size(size: int, strides: int) -> int:
    for _ in range(strides):
        size = (size + 1) // 2  # stride 2, kernel 3 or 5, padding k // 2
    return size


class MultiObjectiveNet(nn.Module):
    """The multi-objective CNN. Input (B, 3, H, W) RGB in 0..1 at the config's input size."""

    arch = "m18"

    def __init__(self, config: ModelConfig):
        super().__init__()
        self.config = config
        w = config.width
        # shared trunk: /2 /4 /8 /16
        self.conv1 = _conv(3, w, k=5, stride=2)
        self.conv2 = _conv(w, 2 * w, stride=2)
        self.conv3 = _conv(2 * w, 4 * w, stride=2)
        self.conv3b = _conv(4 * w, 4 * w)
        self.conv4 = _conv(4 * w, 8 * w, stride=2)
        self.conv4b = _conv(8 * w, 8 * w)
        # mask branch: upsample with skips from the trunk, back to /4, then the two layers transfer trains
        self.mask_conv1 = _conv(8 * w, 4 * w)
        self.mask_conv2 = _conv(8 * w, 2 * w)           # input: mask_conv1 up to /8 ++ conv3b
        self.mask_conv3 = _conv(4 * w, w)               # input: mask_conv2 up to /4 ++ conv2
        self.mask_conv4 = nn.Conv2d(w, 1, kernel_size=1)  # logits at /2, upsampled to the input size
        # regression branch: one more convolution (/32), then fully-connected branches
        self.reg_conv = _conv(8 * w, 8 * w, stride=2)
        h, wd = _stage_size(config.input_height, 5), _stage_size(config.input_width, 5)
        flat = 8 * w * h * wd
        self.joints_fc = nn.Sequential(nn.Linear(flat, 256), nn.ReLU(inplace=True),
                                       nn.Linear(256, 3 * config.n_joints))
        self.base_fc = nn.Sequential(nn.Linear(flat, 128), nn.ReLU(inplace=True), nn.Linear(128, 3))
        self.type_fc = nn.Sequential(nn.Linear(flat, 64), nn.ReLU(inplace=True),
                                     nn.Linear(64, len(config.robots)))

    def features(self, image: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The frozen part: (mask features at /4, flattened regression features)."""
        c1 = self.conv1(image)
        c2 = self.conv2(c1)
        c3 = self.conv3b(self.conv3(c2))
        c4 = self.conv4b(self.conv4(c3))
        m = self.mask_conv1(c4)
        m = F.interpolate(m, size=c3.shape[-2:], mode="bilinear", align_corners=False)
        m = self.mask_conv2(torch.cat([m, c3], dim=1))
        m = F.interpolate(m, size=c2.shape[-2:], mode="bilinear", align_corners=False)
        mask_features = torch.cat([m, c2], dim=1)
        reg_features = torch.flatten(self.reg_conv(c4), 1)
        return mask_features, reg_features

    def heads(self, mask_features: torch.Tensor, reg_features: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """The part transfer learning trains: (mask logits (B,H,W), joints (B,J,3), base (B,3), type logits)."""
        size = (self.config.input_height, self.config.input_width)
        m = self.mask_conv3(mask_features)
        m = F.interpolate(m, scale_factor=2.0, mode="bilinear", align_corners=False)
        m = self.mask_conv4(m)
        mask_logits = F.interpolate(m, size=size, mode="bilinear", align_corners=False)[:, 0]
        joints = self.joints_fc(reg_features).view(-1, self.config.n_joints, 3)
        return mask_logits, joints, self.base_fc(reg_features), self.type_fc(reg_features)

    def forward(self, image: torch.Tensor):
        return self.heads(*self.features(image))

    def predict(self, image: torch.Tensor) -> Prediction:
        return Prediction(*self(image))

    def init_output_bias(self, joints_mean_m: torch.Tensor, base_mean_m: torch.Tensor) -> None:
        """Start the position outputs at the training set's mean (camera frame, m) instead of at 0."""
        with torch.no_grad():
            self.joints_fc[-1].bias.copy_(joints_mean_m.reshape(-1))
            self.base_fc[-1].bias.copy_(base_mean_m.reshape(-1))


def count_parameters(model: nn.Module, trainable_only: bool = False) -> int:
    return sum(p.numel() for p in model.parameters() if p.requires_grad or not trainable_only)
