"""Transfer learning (paper: TRANSFER LEARNING AND TRAINING): copy, freeze, resize heads, cache features.

- Every parameter is copied from the base model. The convolutional layers are frozen except the last two
  of the mask branch (``mask_conv3``, ``mask_conv4``); those and the fully-connected branches train.
- The joints output grows to the new robot's joint count (6 -> 7): the rows of the joints the base model
  had are copied, the new rows start from small random weights and the new data's mean position.
- The type classes are extended with the new robots (the base model's class rows copied).
- The frozen part never changes, so its outputs (``MultiObjectiveNet.features``) are computed once per
  training image and the heads train on that cache: in memory up to a budget, else in files on disk.
"""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import torch
from torch import nn

from .data import ArmDataset, collate
from .model import TRAINABLE_IN_TRANSFER, ModelConfig, MultiObjectiveNet


def is_trainable_in_transfer(name: str) -> bool:
    return name.startswith(TRAINABLE_IN_TRANSFER)


def freeze_for_transfer(model: MultiObjectiveNet) -> list[str]:
    """Freeze every parameter but the transfer-trained layers'; returns the trainable parameter names."""
    trainable = []
    for name, p in model.named_parameters():
        p.requires_grad_(is_trainable_in_transfer(name))
        if p.requires_grad:
            trainable.append(name)
    return trainable


def _resize_linear(old: nn.Linear, out_features: int, keep: list[tuple[int, int]]) -> nn.Linear:
    """A Linear with ``out_features`` outputs; rows ``new_row <- old_row`` copied for each (new, old) pair."""
    new = nn.Linear(old.in_features, out_features)
    with torch.no_grad():
        new.weight.mul_(0.1)
        new.bias.zero_()
        for n, o in keep:
            new.weight[n] = old.weight[o]
            new.bias[n] = old.bias[o]
    return new


def transfer_model(base: MultiObjectiveNet, joint_names: dict[str, list[str]], seed: int = 0) -> MultiObjectiveNet:
    """A model for the base robots plus those of ``joint_names``, every base parameter copied.

    The input size stays the base model's. Joint outputs become max(base, new) joints; type classes are
    the base robots followed by the new ones.
    """
    cfg = base.config
    robots = list(cfg.robots) + [r for r in joint_names if r not in cfg.robots]
    names = dict(cfg.joint_names)
    names.update({r: list(j) for r, j in joint_names.items() if r not in cfg.joint_names})
    new_cfg = ModelConfig(robots=robots, joint_names=names, input_width=cfg.input_width,
                          input_height=cfg.input_height, width=cfg.width)
    torch.manual_seed(seed)
    model = MultiObjectiveNet(new_cfg)
    state = {k: v for k, v in base.state_dict().items()
             if not (k.startswith("joints_fc.2.") or k.startswith("type_fc.2."))}
    missing, unexpected = model.load_state_dict(state, strict=False)
    assert not unexpected and set(missing) == {"joints_fc.2.weight", "joints_fc.2.bias", "type_fc.2.weight",
                                               "type_fc.2.bias"}, (missing, unexpected)
    n_old = 3 * cfg.n_joints
    model.joints_fc[2] = _resize_linear(base.joints_fc[2], 3 * new_cfg.n_joints, [(i, i) for i in range(n_old)])
    model.type_fc[2] = _resize_linear(base.type_fc[2], len(robots), [(i, i) for i in range(len(cfg.robots))])
    return model


def new_joint_rows(base_config: ModelConfig, model: MultiObjectiveNet) -> slice:
    """The joint indices the transfer added (to start from the data's mean)."""
    return slice(base_config.n_joints, model.config.n_joints)


class FeatureCache:
    """``model.features`` of every image of a dataset, computed once; batches of (features, targets).

    Tensors are kept in memory while they fit ``budget_mb``, else written to float32 memory-mapped files
    in ``folder`` (removed by ``close``). The dataset must not augment (the cache would freeze one draw).
    """

    def __init__(self, model: MultiObjectiveNet, dataset: ArmDataset, device: torch.device, budget_mb: float,
                 folder: Path, batch_size: int = 16, progress=None):
        if dataset.augment is not None:
            raise ValueError("a feature cache needs a dataset without augmentation")
        self.dataset = dataset
        self.device = device
        self.folder = Path(folder)
        n = len(dataset)
        with torch.no_grad():
            probe_m, probe_r = model.features(dataset[0]["image"][None].to(device))
        self.mask_shape, self.reg_shape = tuple(probe_m.shape[1:]), tuple(probe_r.shape[1:])
        per_image = 4 * (int(np.prod(self.mask_shape)) + int(np.prod(self.reg_shape)))
        self.nbytes = per_image * n
        self.on_disk = self.nbytes > budget_mb * 2**20
        if self.on_disk:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.mask_f = np.lib.format.open_memmap(self.folder / "mask_features.npy", "w+", np.float32,
                                                    (n, *self.mask_shape))
            self.reg_f = np.lib.format.open_memmap(self.folder / "reg_features.npy", "w+", np.float32,
                                                   (n, *self.reg_shape))
        else:
            self.mask_f = torch.empty((n, *self.mask_shape))
            self.reg_f = torch.empty((n, *self.reg_shape))
        self.masks = torch.empty((n, dataset.size[1], dataset.size[0]), dtype=torch.uint8)
        model.eval()
        with torch.no_grad():
            for start in range(0, n, batch_size):
                rows = [dataset[i] for i in range(start, min(n, start + batch_size))]
                images = torch.stack([r["image"] for r in rows]).to(device)
                m, r = model.features(images)
                end = start + len(rows)
                if self.on_disk:
                    self.mask_f[start:end] = m.cpu().numpy()
                    self.reg_f[start:end] = r.cpu().numpy()
                else:
                    self.mask_f[start:end] = m.cpu()
                    self.reg_f[start:end] = r.cpu()
                self.masks[start:end] = torch.stack([r["mask"] for r in rows]).to(torch.uint8)
                if progress:
                    progress(end, n)
        if self.on_disk:
            self.mask_f.flush()
            self.reg_f.flush()

    def batch(self, indices: list[int]) -> tuple[tuple[torch.Tensor, torch.Tensor], dict[str, torch.Tensor]]:
        """((mask features, regression features), targets) of dataset ``indices``, on the device."""
        idx = np.asarray(indices)
        if self.on_disk:
            order = np.argsort(idx)  # memory-mapped reads in file order
            m = torch.empty((len(idx), *self.mask_shape))
            r = torch.empty((len(idx), *self.reg_shape))
            m[order] = torch.from_numpy(np.ascontiguousarray(self.mask_f[idx[order]]))
            r[order] = torch.from_numpy(np.ascontiguousarray(self.reg_f[idx[order]]))
        else:
            t = torch.as_tensor(idx)
            m, r = self.mask_f[t], self.reg_f[t]
        targets = collate([self.dataset.targets(int(i)) for i in idx])
        targets["mask"] = self.masks[torch.as_tensor(idx)].float()
        targets = {k: v.to(self.device) for k, v in targets.items()}
        return (m.to(self.device), r.to(self.device)), targets

    def close(self) -> None:
        self.mask_f = self.reg_f = None
        if self.on_disk:
            shutil.rmtree(self.folder, ignore_errors=True)


class HeadsOnly(nn.Module):
    """The trainable part as a module of its own (what DistributedDataParallel wraps for cached training)."""

    def __init__(self, model: MultiObjectiveNet):
        super().__init__()
        self.model = model

    def forward(self, mask_features: torch.Tensor, reg_features: torch.Tensor):
        return self.model.heads(mask_features, reg_features)
