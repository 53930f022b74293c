"""The torch device a command runs on."""

from __future__ import annotations

import torch

from armsight.labeler.errors import InputError


def resolve_device(name: str, local_rank: int = 0) -> torch.device:
    """``auto``: CUDA when present (this process's GPU in a data-parallel run), else the CPU."""
    if name == "auto":
        name = "cuda" if torch.cuda.is_available() else "cpu"
    if name.startswith("cuda"):
        if not torch.cuda.is_available():
            raise InputError(f"$device {name}: no CUDA device is available")
        return torch.device(f"cuda:{local_rank}" if name == "cuda" else name)
    if name != "cpu":
        raise InputError(f"$device must be auto, cpu or cuda[:N], got '{name}'")
    return torch.device("cpu")
