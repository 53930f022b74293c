"""Export a labelled dataset to other tools' formats.

``coco``: one COCO JSON file (RLE masks, keypoints base-first, see :mod:`.coco`).
``dream``: a DREAM/NDDS folder of per-frame JSON files and images (see :mod:`.dream`), undistorted to a
pinhole camera by default.
"""

from __future__ import annotations

from pathlib import Path

from ..camera import CameraIntrinsics
from ..dataset import Dataset, Sample, read_dataset
from ..errors import InputError

FORMATS = ("coco", "dream")
BASE_KEYPOINT = "base"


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


def dataset_camera(dataset: Dataset) -> CameraIntrinsics:
    """The dataset's camera; InputError naming dataset.json if it is missing or malformed."""
    try:
        return CameraIntrinsics.from_json(dataset.meta.get("camera"))
    except ValueError as exc:
        raise InputError(str(exc), path=Path(dataset.path) / "dataset.json") from None


def keypoint_names(dataset: Dataset, robot: str) -> list[str]:
    """Keypoint names of ``robot``: ``"base"`` then its joints in dataset.json order."""
    robots = dataset.meta.get("robots") or {}
    if robot not in robots:
        raise InputError(f"robot '{robot}' is not listed under 'robots'", path=dataset.path / "dataset.json")
    return [BASE_KEYPOINT] + list(robots[robot].get("joints", []))


def _pixel(uv: object) -> tuple[float, float] | None:
    """(u, v) in px, or None where the point has no projection (behind the camera, missing)."""
    if not isinstance(uv, (list, tuple)) or len(uv) != 2 or any(c is None for c in uv):
        return None
    return float(uv[0]), float(uv[1])


def sample_keypoints(dataset: Dataset, sample: Sample) -> list[dict]:
    """Base then joints of ``sample``: dicts with ``name``, ``px`` ((u, v) or None, OpenCV pixel
    convention), ``visibility`` (contract string) and ``camera_m`` ([x, y, z], camera frame, metres)."""
    names = keypoint_names(dataset, sample.robot)
    n = len(names) - 1
    sizes = {len(sample.joints_camera_m), len(sample.joints_px), len(sample.joint_visibility), len(sample.q)}
    if sizes != {n}:
        raise InputError(f"sample '{sample.id}' does not have {n} joints as robot '{sample.robot}' has",
                         path=dataset.path / "samples.jsonl")
    px = [sample.base_px] + list(sample.joints_px)
    vis = [sample.base_visibility] + list(sample.joint_visibility)
    xyz = [sample.base_camera_m] + list(sample.joints_camera_m)
    return [{"name": name, "px": _pixel(p), "visibility": v, "camera_m": [float(c) for c in x]}
            for name, p, v, x in zip(names, px, vis, xyz)]
