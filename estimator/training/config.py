"""Training options: ``TrainConfig`` (what ``armsight train`` takes, written into every checkpoint and
RUN_DIR/config.json, checked when made), a data-parallel process's place (``DistInfo``), and what a run returns."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch

from armsight.labeler.errors import InputError

from ..data.augment import AugmentConfig, GeometricAugment, with_appearance
from ..networks.checkpoint import ARCHS
from ..networks.encoders import ENCODERS
from ..networks.keypoint_losses import TERMS as KEYPOINT_TERMS
from ..networks.keypoint_losses import KeypointLossWeights, keypoint_loss
from ..networks.losses import TERMS, LossWeights, multi_objective_loss
from ..networks.m18 import MultiObjectiveNet

APPEARANCES = ("render", "wide")


@dataclass
class TrainConfig:
    """Options of ``armsight train`` (written into every checkpoint and RUN_DIR/config.json)."""

    datasets: list[str]
    out: str
    arch: str = "keypoint"            # keypoint heatmaps (keypoint_model.py) or the paper's "m18" (model.py)
    input_width: int | None = None    # None: the arch's default (keypoint 256 x 212, the paper's; m18 128 x 106)
    input_height: int | None = None
    width: int = 16                   # first-layer channels of the network
    stride: int = 4                   # keypoint arch: heatmap stride (px)
    epochs: int = 30
    batch_size: int = 16              # global batch (split across data-parallel processes)
    lr: float = 1e-3
    lr_final: float = 1e-6
    val_fraction: float = 0.2
    val_split: str = "recording"      # hold out whole recordings; "frame": the paper's random 80/20 of frames
    seed: int = 0
    augment: bool = True
    weights: LossWeights = field(default_factory=LossWeights)
    keypoint_weights: KeypointLossWeights = field(default_factory=KeypointLossWeights)
    crop_probability: float = 0.3     # keypoint arch: share of training images zoomed onto the robot (stage 2)
    device: str = "auto"
    workers: int = 0                  # DataLoader worker processes
    base_run: str | None = None       # --from: start from this run's weights
    transfer: bool = False            # freeze, resize heads, train the transfer layers only
    feature_cache: bool = True        # transfer: train on cached frozen features
    transfer_layers: str = "last"     # transfer: "last" (the paper's: the rest frozen) or "all" (fine-tune all)
    cache_mb: float = 1024.0          # feature cache memory budget; beyond it the cache goes to disk
    image_cache_mb: float = 512.0     # decoded, resized images kept in memory
    encoder: str = "small"            # keypoint arch: "small" (width ``width``) or a pretrained one ("lite0")
    encoder_pretrained: bool = True   # a pretrained encoder starts from its ImageNet weights (False: random)
    encoder_frozen_blocks: int = 0    # its stem and first N blocks stay as loaded
    appearance: str = "render"        # keypoint arch: "render" (the robot as rendered) or "wide" (appearance.py:
                                      # random robot materials, lights, vignetting, photo backgrounds)

    def to_json(self) -> dict:
        data = asdict(self)
        # defaults of options added later are left out, so configs and stage keys from before them stay as
        # they were
        for name, default in (("transfer_layers", "last"), ("encoder", "small"), ("encoder_pretrained", True),
                              ("encoder_frozen_blocks", 0), ("appearance", "render")):
            if data[name] == default:
                del data[name]
        return data

    @classmethod
    def from_json(cls, data: dict) -> "TrainConfig":
        data = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        data["weights"] = LossWeights(**data.get("weights", {}))
        data["keypoint_weights"] = KeypointLossWeights(**data.get("keypoint_weights", {}))
        data.setdefault("val_split", "frame")   # configs written before val_split existed split by frame
        data.setdefault("arch", "m18")          # configs written before the keypoint network are m18
        return cls(**data)

    def __post_init__(self) -> None:
        check_options(self)   # a TrainConfig that exists is one train accepts (InputError naming the setting)

    def input_size(self) -> tuple[int, int]:
        """(width, height) px: as given, else the arch's default."""
        default = (256, 212) if self.arch == "keypoint" else (128, 106)
        return (self.input_width or default[0], self.input_height or default[1])

    def terms(self) -> tuple[str, ...]:
        return KEYPOINT_TERMS if self.arch == "keypoint" else TERMS

    def loss(self, outputs, targets: dict) -> dict[str, torch.Tensor]:
        """The arch's training loss: named terms and ``total``."""
        if self.arch == "keypoint":
            return keypoint_loss(outputs, targets, self.keypoint_weights)
        return multi_objective_loss(outputs, targets, self.weights)


@dataclass
class DistInfo:
    """This process's place in a data-parallel run."""

    rank: int = 0
    world_size: int = 1
    local_rank: int = 0

    @property
    def is_main(self) -> bool:
        return self.rank == 0


@dataclass
class TrainResult:
    run_dir: Path
    epochs_done: int
    log: list[dict]
    model: MultiObjectiveNet
    notes: list[str] = field(default_factory=list)
    meta: dict = field(default_factory=dict)      # as saved in the checkpoint (split, recordings, baseline)


class TrainingInterrupted(Exception):
    """Ctrl-C during training: the state was saved to ``checkpoint`` first."""

    def __init__(self, checkpoint: Path, epoch: int, step: int):
        super().__init__(f"interrupted at epoch {epoch + 1} step {step}; saved {checkpoint}")
        self.checkpoint, self.epoch, self.step = checkpoint, epoch, step


def check_options(config: TrainConfig) -> None:
    if config.arch not in ARCHS:
        raise InputError(f"$arch must be one of {', '.join(ARCHS)}, got '{config.arch}'")
    in_w, in_h = config.input_size()
    if in_w < 32 or in_h < 32:
        raise InputError(f"input size must be at least 32x32, got {in_w}x{in_h}")
    if config.epochs < 1 or config.batch_size < 1:
        raise InputError("$epochs and $batch_size must be positive")
    if config.encoder not in ENCODERS:
        raise InputError(f"$encoder must be one of {', '.join(ENCODERS)}, got '{config.encoder}'")
    if config.encoder != "small" and config.arch != "keypoint":
        raise InputError(f"$encoder {config.encoder} needs the keypoint arch")
    if config.appearance not in APPEARANCES:
        raise InputError(f"$appearance must be one of {', '.join(APPEARANCES)}, got '{config.appearance}'")


def keypoint_augment(crop_probability: float = 0.3, wide_appearance: bool = False) -> AugmentConfig:
    """The keypoint arch's training augmentation (augment.py): zoom, shift, turn, crops onto the robot (what
    the second stage sees), new backgrounds, occluders, photometric jitter; with ``wide_appearance`` also random
    robot materials, lights, vignetting, photo backgrounds and wider jitter (appearance.py)."""
    return with_appearance(AugmentConfig(geometric=GeometricAugment(crop_probability=crop_probability,
                                                                    crop_fill_range=(0.5, 0.9))), wide_appearance)
