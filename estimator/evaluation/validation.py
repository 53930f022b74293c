"""Validation: the losses and figures of a model over batches of a dataset, the same code for the training
loop's validation and for ``evaluate``; batches from images or from a transfer's feature cache."""

from __future__ import annotations

import torch
from torch import nn

from ..data.baseline import Baseline
from ..data.datasets import (
    ArmDataset,
    collate,
)
from ..networks.keypoint_model import KeypointEstimator
from ..networks.losses import LossWeights
from ..networks.m18 import MultiObjectiveNet
from .metrics import Accumulator


def _to(batch: dict, device: torch.device) -> dict:
    return {k: v.to(device, non_blocking=True) for k, v in batch.items()}


@torch.no_grad()
def validate(model: MultiObjectiveNet, batches, robots: list[str], weights: LossWeights, contexts=None,
             baseline: Baseline | None = None, keep_predictions: bool = False) -> Accumulator:
    """Losses and errors of ``model`` over ``batches`` of (inputs, targets); the module calls the full model
    or, for cached features, the heads. ``contexts``, ``baseline`` and ``keep_predictions`` as in
    metrics.Accumulator."""
    model.eval()
    acc = Accumulator(robots, weights, keep_predictions=keep_predictions, contexts=contexts, baseline=baseline)
    for inputs, targets in batches:
        acc.add(model_outputs(model, inputs, targets), targets)
    return acc


def model_outputs(model: nn.Module, inputs: tuple, targets: dict):
    """The common outputs (mask logits, joints (B, J, 3) m, base (B, 3) m, type logits) of either arch,
    from images (``inputs`` = (image,)) or from a transfer feature cache (the heads' inputs); the keypoint
    arch back-projects with the batch's ``K_input`` and ``distortion`` and keeps the mask components its
    skeleton runs through (``KeypointEstimator.robot_mask_logits``: validation and evaluation score the mask
    the pipeline gives)."""
    if isinstance(model, KeypointEstimator):
        raw = model.raw(inputs[0]) if len(inputs) == 1 else model.heads(*inputs)
        _, joints, base, types = model.outputs_of(raw, targets["K_input"], targets.get("distortion"))
        return model.robot_mask_logits(raw), joints, base, types
    return model(*inputs) if len(inputs) == 1 else model.heads(*inputs)


class Batches:
    """Iterates (inputs, targets) for lists of dataset indices, from images or from a feature cache."""

    def __init__(self, dataset: ArmDataset, device: torch.device, workers: int = 0, cache=None):
        self.dataset, self.device, self.workers, self.cache = dataset, device, workers, cache

    def __call__(self, index_batches: list[list[int]]):
        if self.cache is not None:
            for idx in index_batches:
                yield self.cache.batch(idx)
            return
        if not index_batches:
            return
        loader = torch.utils.data.DataLoader(self.dataset, batch_sampler=index_batches, collate_fn=collate,
                                             num_workers=self.workers, persistent_workers=False)
        for batch in loader:
            batch = _to(batch, self.device)
            yield (batch.pop("image"),), batch
