"""DREAM export: a folder in the NDDS layout that NVlabs/DREAM's loaders read.

Layout (as ``dream.utilities.find_ndds_data_in_dir`` expects): ``_camera_settings.json``,
``_object_settings.json``, and per sample (running index ``NNNNNN`` from 000000) ``NNNNNN.json``, the
image hard-linked or copied as ``NNNNNN.rgb.png`` and, an armsight extension, the mask as ``NNNNNN.cs.png``
(255 = the frame's robot, 0 = not robot; DREAM reads it as its "class segmentation" image if asked).

Followed from DREAM and its readers (e.g. RoboPose's DREAM loader):
- ``_camera_settings.json``: ``camera_settings[0]`` with ``intrinsic_settings`` ``fx fy cx cy s`` (px) and
  ``captured_image_size`` ``width height``; ``horizontal_fov`` (degrees) as NDDS writes it, and also
  ``hfov``/``resolution`` inside ``intrinsic_settings`` as DREAM's own test file has them. DREAM uses only
  K: distortion is not part of the format and is kept under ``armsight.distortion`` (OpenCV k1 k2 p1 p2 k3).
- Per frame: ``objects[i]`` with ``class`` (the robot), ``location`` and ``keypoints`` (``name``,
  ``location``, ``projected_location``); the joint state under the frame-level ``sim_state.joints``
  (``name``, ``position`` in rad), where DREAM's data put it.
- Units: ``location`` values are in CENTIMETRES in the camera frame (OpenCV optical frame: x right,
  y down, z forward), as in DREAM's synthetic NDDS data (RoboPose scales them by 0.01; DREAM's real-robot
  data use metres). ``projected_location`` is [u, v] in px of the image as labelled (distortion included,
  pixel centre at integer coordinates); a point behind the camera gets ``[-999.99, -999.99]``, which DREAM
  treats as out of frame. ``camera_data`` is the identity (the camera is the world frame).

Our choices where DREAM has nothing to follow: keypoints are ``"base"`` then the joint names (dataset.json
order), base first; ``objects[i].visibility`` is 1 when any keypoint is ``visible``, else 0 (NDDS gives a
visible fraction). Each frame's ``armsight`` key holds the sample as in samples.jsonl (metres, pixels,
visibility strings, ids), so nothing is lost.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from ..camera import CameraIntrinsics
from ..dataset import Dataset, Sample, atomic_folder, link_or_copy
from ..errors import InputError
from . import dataset_camera, sample_keypoints

CM_PER_M = 100.0
NO_PROJECTION_PX = [-999.99, -999.99]


def export_dream(dataset: Dataset, out: Path, overwrite: bool = False) -> Path:
    """Write ``dataset`` as a DREAM/NDDS folder at ``out`` (atomically); returns ``out``."""
    out = Path(out)
    camera = dataset_camera(dataset)
    robots = list(dataset.meta.get("robots") or {})
    with atomic_folder(out, overwrite=overwrite) as tmp:
        _write_json(tmp / "_camera_settings.json", camera_settings(camera))
        _write_json(tmp / "_object_settings.json", object_settings(robots))
        for n, sample in enumerate(dataset.samples):
            name = f"{n:06d}"
            _write_json(tmp / f"{name}.json", frame_json(dataset, sample))
            rgb = _source(dataset, sample.rgb)
            link_or_copy(rgb, tmp / f"{name}.rgb{rgb.suffix or '.png'}")
            link_or_copy(_source(dataset, sample.mask), tmp / f"{name}.cs.png")
    return out


def _source(dataset: Dataset, relative: str) -> Path:
    """An image of the dataset that must exist; InputError naming it otherwise."""
    path = dataset.image_path(relative)
    if not path.is_file():
        raise InputError("image not found", path=path)
    return path


def _write_json(path: Path, data: dict) -> None:
    path.write_text(json.dumps(data, indent=1, allow_nan=False) + "\n")


def to_cm(point_m: list[float]) -> list[float]:
    """[x, y, z] metres -> centimetres (same frame)."""
    return [float(c) * CM_PER_M for c in point_m]


def camera_settings(camera: CameraIntrinsics) -> dict:
    """``_camera_settings.json``: intrinsics in px, horizontal field of view in degrees."""
    hfov = math.degrees(2.0 * math.atan(camera.width / (2.0 * camera.fx)))
    size = {"width": camera.width, "height": camera.height}
    return {"camera_settings": [{
        "name": "camera", "horizontal_fov": hfov,
        "intrinsic_settings": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy, "s": 0,
                               "hfov": hfov, "resolution": dict(size)},
        "captured_image_size": size,
        "armsight": {"distortion": list(camera.distortion)},
    }]}


def object_settings(robots: list[str]) -> dict:
    """``_object_settings.json``: one exported class per robot; masks mark the robot with 255."""
    return {"exported_object_classes": robots,
            "exported_objects": [{"class": r, "segmentation_class_id": 255} for r in robots]}


def frame_json(dataset: Dataset, sample: Sample) -> dict:
    """One frame's JSON: the robot as an NDDS object (cm, camera frame), its joint state (rad) and the
    source sample (metres, px)."""
    keypoints = sample_keypoints(dataset, sample)
    obj = {
        "class": sample.robot,
        "visibility": int(any(kp["visibility"] == "visible" for kp in keypoints)),
        "location": to_cm(sample.base_camera_m),
        "keypoints": [{"name": kp["name"], "location": to_cm(kp["camera_m"]),
                       "projected_location": list(kp["px"] or NO_PROJECTION_PX)} for kp in keypoints],
    }
    names = [kp["name"] for kp in keypoints[1:]]
    joints = [{"name": name, "position": float(q)} for name, q in zip(names, sample.q)]
    return {"camera_data": {"location_worldframe": [0.0, 0.0, 0.0],
                            "quaternion_xyzw_worldframe": [0.0, 0.0, 0.0, 1.0]},
            "objects": [obj],
            "sim_state": {"joints": joints},
            "armsight": sample.to_json()}
