"""What every export writes for a sample: the dataset's camera, the keypoint names (base first) and each
keypoint's pixel and visibility."""

from __future__ import annotations

from pathlib import Path

from ..camera import CameraIntrinsics
from ..dataset import Dataset, Sample
from ..errors import InputError

BASE_KEYPOINT = "base"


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
