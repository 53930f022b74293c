"""COCO export: one JSON file with images, one category per robot and one annotation per sample.

- ``images[].file_name`` is the sample's rgb path relative to the dataset folder.
- ``categories``: ``name`` the robot, ``supercategory`` ``"robot"``, ``keypoints`` ``["base", joints...]``
  (dataset.json order), ``skeleton`` the chain ``[[1, 2], [2, 3], ...]`` (1-based, as COCO).
- ``annotations[].segmentation``: COCO compressed RLE of the mask (``counts`` a str); ``area`` its pixel
  count; ``bbox`` ``[x, y, w, h]`` of the mask in COCO's continuous coordinates (pixel i spans [i, i+1]).
  With an empty mask, ``area`` is 0 and ``bbox`` spans the labelled keypoints (``[0, 0, 0, 0]`` if none).
- ``keypoints``: flat ``[x, y, v, ...]``, base first, in px with the pixel centre at integer coordinates
  (armsight's/OpenCV's convention, which is also how COCO's own keypoints are given). ``v``: 2 visible,
  1 occluded (labelled, not visible), 0 out of frame or no projection (then x = y = 0). ``unknown`` (in frame,
  labelled without depth, so not checked for occlusion) is 2: its position is exact, COCO has no "not
  checked" flag, and v = 1 would claim an occlusion nobody saw; COCO's evaluation (OKS) and most trainers
  treat v = 1 and v = 2 alike, and those that use v = 2 only should read ``keypoints_visibility``.
- Extensions (ignored by COCO tools): ``keypoints_visibility`` (base then joints, armsight's strings
  ``visible``/``occluded``/``unknown``/``out_of_frame``), ``occlusion_checked`` (False for a frame labelled
  without depth: its mask is the whole rendered robot, occluders included), ``keypoints_camera_m`` (base then
  joints, [x, y, z] in the camera frame, metres), ``q`` (joint positions, rad), ``sample_id``;
  ``info.camera`` the intrinsics, ``info.source_dataset`` the dataset folder.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from pycocotools import mask as mask_utils

from ..dataset import Dataset, Sample, atomic_file
from ..errors import InputError
from ..frame_labels import OCCLUDED, OUT_OF_FRAME, UNKNOWN, VISIBLE
from .keypoints import dataset_camera, keypoint_names, sample_keypoints

COCO_VISIBILITY = {VISIBLE: 2, OCCLUDED: 1, UNKNOWN: 2, OUT_OF_FRAME: 0}


def export_coco(dataset: Dataset, out: Path, overwrite: bool = False) -> Path:
    """Write ``dataset`` as one COCO JSON file at ``out`` (atomically); returns ``out``."""
    out = Path(out)
    if out.is_dir():
        raise InputError("output is a folder; COCO export writes one JSON file", path=out)
    doc = coco_document(dataset)
    with atomic_file(out, overwrite=overwrite) as tmp:
        tmp.write_text(json.dumps(doc, allow_nan=False) + "\n")
    return out


def coco_document(dataset: Dataset) -> dict:
    """The whole COCO dict for ``dataset``."""
    categories = _categories(dataset)
    category_id = {c["name"]: c["id"] for c in categories}
    images, annotations = [], []
    for n, sample in enumerate(dataset.samples, start=1):
        if sample.robot not in category_id:
            raise InputError(f"sample '{sample.id}' has robot '{sample.robot}', not listed under 'robots'",
                             path=dataset.path / "samples.jsonl")
        mask = dataset.load_mask(sample)
        images.append({"id": n, "file_name": sample.rgb, "width": int(mask.shape[1]),
                       "height": int(mask.shape[0])})
        annotations.append(_annotation(dataset, sample, mask, image_id=n, ann_id=n,
                                       category_id=category_id[sample.robot]))
    return {"info": _info(dataset), "licenses": [], "images": images, "annotations": annotations,
            "categories": categories}


def _info(dataset: Dataset) -> dict:
    camera = dataset_camera(dataset).to_json()
    return {"description": "armsight labelled dataset", "source_dataset": str(Path(dataset.path).resolve()),
            "camera": camera, "units": "px for keypoints/bbox; metres, camera frame (OpenCV) for "
                                       "keypoints_camera_m; radians for q"}


def _categories(dataset: Dataset) -> list[dict]:
    """One category per robot of dataset.json, ids from 1 in its order."""
    categories = []
    for n, robot in enumerate(dataset.meta.get("robots") or {}, start=1):
        names = keypoint_names(dataset, robot)
        skeleton = [[i, i + 1] for i in range(1, len(names))]
        categories.append({"id": n, "name": robot, "supercategory": "robot", "keypoints": names,
                           "skeleton": skeleton})
    return categories


def encode_mask(mask: np.ndarray) -> dict:
    """COCO compressed RLE of a boolean (H, W) mask, ``counts`` decoded to str for JSON."""
    rle = mask_utils.encode(np.asfortranarray(mask.astype(np.uint8)))
    return {"size": [int(s) for s in rle["size"]], "counts": rle["counts"].decode("ascii")}


def coco_keypoints(keypoints: list[dict], sample_id: str) -> tuple[list[float], int]:
    """Flat COCO ``[x, y, v, ...]`` and the count of labelled keypoints (v > 0)."""
    flat: list[float] = []
    for kp in keypoints:
        if kp["visibility"] not in COCO_VISIBILITY:
            raise InputError(f"sample '{sample_id}': unknown visibility '{kp['visibility']}' for "
                             f"'{kp['name']}' (valid: {', '.join(COCO_VISIBILITY)})")
        v = COCO_VISIBILITY[kp["visibility"]] if kp["px"] is not None else 0
        x, y = kp["px"] if v > 0 else (0.0, 0.0)
        flat += [x, y, v]
    return flat, sum(1 for v in flat[2::3] if v > 0)


def _keypoint_bbox(flat: list[float]) -> list[float]:
    """[x, y, w, h] spanning the labelled keypoints, [0, 0, 0, 0] if none."""
    pts = np.array([(x, y) for x, y, v in zip(flat[0::3], flat[1::3], flat[2::3]) if v > 0])
    if len(pts) == 0:
        return [0.0, 0.0, 0.0, 0.0]
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    return [float(lo[0]), float(lo[1]), float(hi[0] - lo[0]), float(hi[1] - lo[1])]


def _annotation(dataset: Dataset, sample: Sample, mask: np.ndarray, image_id: int, ann_id: int,
                category_id: int) -> dict:
    keypoints = sample_keypoints(dataset, sample)
    flat, labelled = coco_keypoints(keypoints, sample.id)
    rle = encode_mask(mask)
    area = int(mask.sum())
    if area > 0:
        bbox = [float(b) for b in mask_utils.toBbox({**rle, "counts": rle["counts"].encode("ascii")})]
    else:
        bbox = _keypoint_bbox(flat)
    return {"id": ann_id, "image_id": image_id, "category_id": category_id, "iscrowd": 0,
            "segmentation": rle, "area": area, "bbox": bbox, "keypoints": flat, "num_keypoints": labelled,
            "keypoints_visibility": [kp["visibility"] if v > 0 else OUT_OF_FRAME
                                     for kp, v in zip(keypoints, flat[2::3])],
            "occlusion_checked": bool(sample.occlusion_checked),
            "keypoints_camera_m": [kp["camera_m"] for kp in keypoints],
            "q": [float(q) for q in sample.q], "sample_id": sample.id}
