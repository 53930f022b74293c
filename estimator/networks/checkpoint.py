"""Run folders and checkpoints: one file holds model, optimizer, scheduler, epoch, config and robot metadata.

RUN_DIR/checkpoint.pt is rewritten (atomically) after every epoch and on Ctrl-C. It holds only plain
types and tensors, so ``torch.load(weights_only=True)`` reads it.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path

import torch

from armsight.labeler.dataset import atomic_file
from armsight.labeler.errors import InputError

from .keypoint_model import KeypointEstimator, KeypointNetConfig
from .m18 import ModelConfig, MultiObjectiveNet

ARCHS = ("keypoint", "m18")   # the default first: keypoint heatmaps; m18 is the paper's network


def model_of_config(model_config: dict):
    """A new network (KeypointEstimator or MultiObjectiveNet) from a checkpoint's ``model_config``;
    configs without ``arch`` (written before the keypoint network) are m18."""
    if model_config.get("arch", "m18") == "keypoint":
        return KeypointEstimator(KeypointNetConfig.from_json(model_config))
    return MultiObjectiveNet(ModelConfig.from_json(model_config))

FORMAT = "armsight-estimator/1"
CHECKPOINT = "checkpoint.pt"


def save_checkpoint(path: Path, state: dict) -> None:
    with atomic_file(path) as tmp:
        torch.save(dict(state, format=FORMAT), tmp)


def write_model_setting(checkpoint: str | Path, name: str, value: float, meta_key: str, record: dict,
                        what: str) -> Path:
    """Set a keypoint model's inference setting ``name`` (model config) to ``value`` and keep ``record`` (how it
    was chosen) as ``meta_key`` in its meta, atomically, weights untouched; ``what`` names the setting in the
    error for an m18 checkpoint. Returns the file written."""
    return write_model_settings(checkpoint, {name: float(value)}, meta_key, record, what)


def write_model_settings(checkpoint: str | Path, settings: dict, meta_key: str, record: dict, what: str) -> Path:
    """``write_model_setting`` for several settings at once (``settings``: config name -> value, as given)."""
    path = Path(checkpoint)
    path = path / CHECKPOINT if path.is_dir() else path
    state = load_checkpoint(path)
    if state["model_config"].get("arch", "m18") != "keypoint":
        raise InputError(f"{what} is a keypoint-arch setting (this is the paper's m18 network)", path=path)
    state["model_config"] = {**state["model_config"], **settings}
    state["meta"] = {**state["meta"], meta_key: record}
    save_checkpoint(path, state)
    return path


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict:
    """Read a checkpoint; InputError naming the file if it is missing, corrupt or not ours."""
    path = Path(path)
    if path.is_dir():
        path = path / CHECKPOINT
    if not path.is_file():
        raise InputError("no checkpoint (not an armsight run folder)", path=path)
    try:
        state = torch.load(path, map_location=map_location, weights_only=True)
    except (RuntimeError, EOFError, pickle.UnpicklingError, zipfile.BadZipFile, ValueError, OSError) as exc:
        raise InputError(f"corrupt checkpoint ({type(exc).__name__}: {str(exc).splitlines()[0][:120]})",
                         path=path) from None
    if not isinstance(state, dict) or state.get("format") != FORMAT:
        raise InputError(f"not an armsight checkpoint (expected format {FORMAT})", path=path)
    for key in ("model", "model_config", "meta", "config"):
        if key not in state:
            raise InputError(f"checkpoint has no '{key}'", path=path)
    return state


def model_from_checkpoint(state: dict, path: object = None):
    """Rebuild the network of a checkpoint (in eval mode, on the CPU)."""
    try:
        model = model_of_config(state["model_config"])
    except (TypeError, ValueError, KeyError) as exc:
        raise InputError(f"checkpoint has a bad model config: {exc}", path=path) from None
    try:
        model.load_state_dict(state["model"])
    except RuntimeError as exc:
        raise InputError(f"checkpoint weights do not fit its model config: {str(exc).splitlines()[0][:160]}",
                         path=path) from None
    return model.eval()


def load_run(run_dir: str | Path, device: str | torch.device = "cpu"):
    """(model on ``device`` in eval mode, run metadata) of a run folder or checkpoint file."""
    path = Path(run_dir)
    state = load_checkpoint(path)
    model = model_from_checkpoint(state, path).to(device)
    return model, state["meta"]
