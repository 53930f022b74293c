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

from ..data.datasets import ArmDataset, collate
from ..networks.keypoint_model import KeypointEstimator, KeypointNetConfig
from ..networks.m18 import TRAINABLE_IN_TRANSFER, ModelConfig, MultiObjectiveNet


def is_trainable_in_transfer(name: str, prefixes: tuple[str, ...] = TRAINABLE_IN_TRANSFER) -> bool:
    return name.startswith(prefixes)


def trainable_prefixes(model: nn.Module) -> tuple[str, ...]:
    """Parameter-name prefixes transfer trains: m18's last mask layers and fully-connected branches; the
    keypoint arch's last up block, its heads and its global head."""
    if isinstance(model, KeypointEstimator):
        return (f"net.up.{len(model.net.up) - 1}.", "net.heatmap_head.", "net.depth_head.", "net.mask_head.",
                "net.global_head.")
    return TRAINABLE_IN_TRANSFER


TRANSFER_LAYERS = ("last", "all")   # the paper's frozen trunk; every layer fine-tuned


def freeze_for_transfer(model: nn.Module, layers: str = "last") -> list[str]:
    """Freeze every parameter but the transfer-trained layers' (``layers="last"``, the paper's; ``"all"``:
    none frozen, the whole network fine-tuned); returns the trainable parameter names."""
    if layers not in TRANSFER_LAYERS:
        raise ValueError(f"transfer layers must be one of {TRANSFER_LAYERS}, got {layers!r}")
    trainable = []
    prefixes = trainable_prefixes(model)
    for name, p in model.named_parameters():
        p.requires_grad_(layers == "all" or is_trainable_in_transfer(name, prefixes))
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


def grown_robots(robots: list[str], known: dict[str, list[str]], joint_names: dict[str, list[str]]
                 ) -> tuple[list[str], dict[str, list[str]]]:
    """(type classes, robot -> joints) after transfer: the base robots first, then the new ones."""
    names = dict(known)
    names.update({r: list(j) for r, j in joint_names.items() if r not in known})
    return list(robots) + [r for r in joint_names if r not in robots], names


def transfer_model(base: nn.Module, joint_names: dict[str, list[str]], seed: int = 0,
                   reach_m: dict[str, float] | None = None) -> nn.Module:
    """A model for the base robots plus those of ``joint_names``, every base parameter copied.

    The input size stays the base model's. Joint outputs become max(base, new) joints; type classes are
    the base robots followed by the new ones. A keypoint base needs the new robots' ``reach_m``.
    """
    if isinstance(base, KeypointEstimator):
        return transfer_keypoint_model(base, joint_names, reach_m or {}, seed)
    cfg = base.config
    robots, names = grown_robots(cfg.robots, cfg.joint_names, joint_names)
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


def transfer_keypoint_model(base: KeypointEstimator, joint_names: dict[str, list[str]],
                            reach_m: dict[str, float], seed: int = 0) -> KeypointEstimator:
    """The keypoint arch's transfer model: every base parameter copied; a robot with more joints adds
    keypoints whose heatmap and depth filters (and visibility row) start as copies of the last base keypoint's
    (the nearest joint along the chain), type rows of new robots start small."""
    cfg = base.config
    robots, names = grown_robots(cfg.robots, cfg.joint_names, joint_names)
    reach = dict(cfg.reach_m)
    missing = [r for r in robots if r not in reach and r not in reach_m]
    if missing:
        raise ValueError(f"no reach_m for new robots {missing}")
    reach.update({r: float(v) for r, v in reach_m.items() if r not in reach})
    new_cfg = KeypointNetConfig(**{**cfg.to_json(), "robots": robots, "joint_names": names, "reach_m": reach})
    torch.manual_seed(seed)
    model = KeypointEstimator(new_cfg)
    k_old, k_new = cfg.n_keypoints, new_cfg.n_keypoints
    keypoint_rows = [(i, i) for i in range(k_old)] + [(i, k_old - 1) for i in range(k_old, k_new)]
    state = base.state_dict()
    heads = ("net.heatmap_head.", "net.depth_head.", "net.global_head.2.")
    missing_keys, unexpected = model.load_state_dict({k: v for k, v in state.items() if not k.startswith(heads)},
                                                     strict=False)
    assert not unexpected and all(k.startswith(heads) for k in missing_keys), (missing_keys, unexpected)
    with torch.no_grad():
        for new, old in ((model.net.heatmap_head, base.net.heatmap_head), (model.net.depth_head, base.net.depth_head)):
            for n, o in keypoint_rows:
                new.weight[n] = old.weight[o]
                new.bias[n] = old.bias[o]
    t_old, t_new = len(cfg.robots), len(robots)
    rows = [(i, i) for i in range(t_old)] + [(t_new, t_old)]               # types, then log_gamma
    rows += [(t_new + 1 + n, t_old + 1 + o) for n, o in keypoint_rows]      # visibility
    model.net.global_head[2] = _resize_linear(base.net.global_head[2], t_new + 1 + k_new, rows)
    return model


def new_joint_rows(base_config: ModelConfig, model: MultiObjectiveNet) -> slice:
    """The joint indices the transfer added (to start from the data's mean)."""
    return slice(base_config.n_joints, model.config.n_joints)


def _wait_for_every_rank() -> None:
    """A barrier when this process is one of several ranks of a torch.distributed run, else nothing."""
    dist = torch.distributed
    if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
        dist.barrier()


class FeatureCache:
    """``model.features`` of every image of a dataset, computed once; batches of (features, targets).

    Works for either arch (features are a tuple of tensors). Tensors are kept in memory while they fit
    ``budget_mb``, else written to float32 memory-mapped files in ``folder`` (removed by ``close``). The
    dataset must not augment (the cache would freeze one draw); its targets are kept beside the features.

    In a data-parallel run (a torch.distributed process group of several ranks) every rank builds its cache
    together: a barrier comes before any rank touches ``folder``, so rank 0 has made (or replaced) the run
    folder the caches live in before another rank creates its ``.feature_cache-N`` inside it.
    """

    def __init__(self, model: nn.Module, dataset: ArmDataset, device: torch.device, budget_mb: float,
                 folder: Path, batch_size: int = 16, progress=None):
        if dataset.augment is not None:
            raise ValueError("a feature cache needs a dataset without augmentation")
        self.dataset = dataset
        self.device = device
        self.folder = Path(folder)
        n = len(dataset)
        with torch.no_grad():
            probe = model.features(dataset[0]["image"][None].to(device))
        self.shapes = [tuple(p.shape[1:]) for p in probe]
        self.nbytes = 4 * n * sum(int(np.prod(shape)) for shape in self.shapes)
        self.on_disk = self.nbytes > budget_mb * 2**20
        _wait_for_every_rank()
        if self.on_disk:
            self.folder.mkdir(parents=True, exist_ok=True)
            self.features = [np.lib.format.open_memmap(self.folder / f"features_{k}.npy", "w+", np.float32,
                                                       (n, *shape)) for k, shape in enumerate(self.shapes)]
        else:
            self.features = [torch.empty((n, *shape)) for shape in self.shapes]
        self.targets: dict[str, torch.Tensor] = {}
        model.eval()
        with torch.no_grad():
            for start in range(0, n, batch_size):
                rows = [dataset[i] for i in range(start, min(n, start + batch_size))]
                images = torch.stack([r["image"] for r in rows]).to(device)
                end = start + len(rows)
                for store, f in zip(self.features, model.features(images)):
                    store[start:end] = f.cpu().numpy() if self.on_disk else f.cpu()
                batch = collate([{k: v for k, v in r.items() if k != "image"} for r in rows])
                batch["mask"] = batch["mask"].to(torch.uint8)
                for k, v in batch.items():
                    if k not in self.targets:
                        self.targets[k] = torch.empty((n, *v.shape[1:]), dtype=v.dtype)
                    self.targets[k][start:end] = v
                if progress:
                    progress(end, n)
        if self.on_disk:
            for f in self.features:
                f.flush()

    def batch(self, indices: list[int]) -> tuple[tuple[torch.Tensor, ...], dict[str, torch.Tensor]]:
        """(features, targets) of dataset ``indices``, on the device."""
        idx = np.asarray(indices)
        t = torch.as_tensor(idx)
        if self.on_disk:
            order = np.argsort(idx)  # memory-mapped reads in file order
            feats = []
            for store, shape in zip(self.features, self.shapes):
                f = torch.empty((len(idx), *shape))
                f[order] = torch.from_numpy(np.ascontiguousarray(store[idx[order]]))
                feats.append(f)
        else:
            feats = [store[t] for store in self.features]
        targets = {k: v[t] for k, v in self.targets.items()}
        targets["mask"] = targets["mask"].float()
        targets = {k: v.to(self.device) for k, v in targets.items()}
        return tuple(f.to(self.device) for f in feats), targets

    def close(self) -> None:
        self.features = []
        if self.on_disk:
            shutil.rmtree(self.folder, ignore_errors=True)


class HeadsOnly(nn.Module):
    """The trainable part as a module of its own (what DistributedDataParallel wraps for cached training)."""

    def __init__(self, model: nn.Module):
        super().__init__()
        self.model = model

    def forward(self, *features: torch.Tensor):
        return self.model.heads(*features)
