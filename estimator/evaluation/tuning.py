"""What the validation tuners (tune_inference.py, mask_threshold.py, silhouette_gate.py) share: the
validation items of a checkpoint in its training dataset, grouped by recording or spread out; each tuner
chooses its setting on them and writes it into the checkpoint (networks/checkpoint.write_model_setting)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from armsight.labeler.errors import InputError


def validation_indices(meta: dict, data, recordings: int, where: Path) -> list[int]:
    """Items of ``data`` in the first ``recordings`` of the checkpoint's validation recordings (InputError
    naming ``where`` when it lists none, or none is in the dataset)."""
    val = sorted(meta.get("val_sessions") or [])[:recordings]
    if not val:
        raise InputError("the checkpoint lists no validation recordings (trained without a recording split)",
                         path=where)
    indices = [i for i, it in enumerate(data.items) if it.session in set(val)]
    if not indices:
        raise InputError("none of the checkpoint's validation recordings is in the dataset (give the dataset "
                         "it trained on)", path=where)
    return indices


def by_recording(data, indices: list[int]) -> dict[str, list[int]]:
    """The items ``indices`` grouped by recording, in order."""
    out: dict[str, list[int]] = {}
    for i in indices:
        out.setdefault(data.recordings[i], []).append(i)
    return out


def validation_items(meta: dict, data, recordings: int, where: Path) -> tuple[list[int], str]:
    """Items of ``data`` the checkpoint validated on and the protocol they stand for: its first
    ``recordings`` validation recordings where it split by recording, else its validation frames (InputError
    naming ``where`` when there are none in ``data``)."""
    if meta.get("val_split", "recording") == "recording":
        return validation_indices(meta, data, recordings, where), "held-out recordings"
    ids = set(meta.get("val_ids") or [])
    indices = [i for i, it in enumerate(data.items) if it.sample.id in ids]
    if not indices:
        raise InputError("none of the checkpoint's validation frames is in the dataset (give the dataset it "
                         "trained on)", path=where)
    return indices, "validation frames of the training recordings"


def spread(indices: list[int], at_most: int) -> list[int]:
    """At most ``at_most`` of ``indices``, evenly spread, in order."""
    if len(indices) <= at_most:
        return list(indices)
    return [indices[int(round(k))] for k in np.linspace(0, len(indices) - 1, at_most)]
