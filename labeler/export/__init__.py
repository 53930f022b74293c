"""Export a labelled dataset to other tools' formats.

``coco``: one COCO JSON file (RLE masks, keypoints base-first, see :mod:`.coco`).
``dream``: a DREAM/NDDS folder of per-frame JSON files and images (see :mod:`.dream`), undistorted to a
pinhole camera by default.
"""

from __future__ import annotations

from pathlib import Path

from ..dataset import read_dataset
from ..errors import InputError

FORMATS = ("coco", "dream")


def export_dataset(dataset_path: str | Path, fmt: str, out: str | Path, overwrite: bool = False,
                   undistort: bool = True) -> Path:
    """Export the dataset folder ``dataset_path`` as ``fmt`` to ``out``; returns the written path.

    ``undistort`` (DREAM only): for a camera with distortion write undistorted images, masks and pinhole
    projections (what DREAM assumes); False keeps them as labelled. COCO always keeps the labelled images.

    Raises InputError for an unknown format, bad input or an existing ``out`` (unless ``overwrite``).
    """
    name = str(fmt).strip().lower()
    if name not in FORMATS:
        raise InputError(f"unknown export format '{fmt}'; valid: {', '.join(FORMATS)}")
    dataset = read_dataset(dataset_path)
    if name == "coco":
        from .coco import export_coco

        return export_coco(dataset, Path(out), overwrite=overwrite)
    from .dream import export_dream

    return export_dream(dataset, Path(out), overwrite=overwrite, undistort=undistort)
