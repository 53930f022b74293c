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
  data use metres). ``projected_location`` is [u, v] in px of the exported image (pixel centre at integer
  coordinates); a point behind the camera gets ``[-999.99, -999.99]``, which DREAM treats as out of frame.
  ``camera_data`` is the identity (the camera is the world frame).

Lens distortion: DREAM (and CtRNet, which reads DREAM's data) assumes a pinhole camera, ``projected_location
= K @ location / z``. For a camera with distortion the export therefore undistorts by default
(``undistort=True``): images are resampled with ``cv2.initUndistortRectifyMap`` + ``cv2.remap`` (bilinear for
RGB, nearest for masks; depth, should it ever be exported, must be nearest too), ``projected_location`` is
``K_new @ location / z`` computed from the known 3D locations (exact to float rounding), and
``_camera_settings.json`` holds ``K_new`` with zero distortion (the source camera under ``armsight.source_camera``).
``K_new = K``: same resolution and focal length, so pixel scale and the principal point match the camera's
factory/calibrated intrinsics that a DREAM user already has, and nothing is zoomed. The price: pixels whose
source lies off the raw image are 0 (black, not robot; for the Kinect v2 preset 166 pixels, 0.08 %, along the
middle of the top and bottom edges, bilinear RGB fading there), and the raw corners that the barrel
distortion pulled in (up to ~20 px) fall off the undistorted image. ``getOptimalNewCameraMatrix(alpha=0)``
would remove the black pixels, but changes K (for the Kinect v2 preset fx 360.8, fy 366.2: no longer square
pixels) and crops more. A keypoint is in frame in the undistorted image when it was in frame in the
source image and ``K_new @ location / z`` lies on the image (so every in-frame keypoint sits on real pixels);
its visibility is the source one, or ``out_of_frame`` where it left the frame. ``undistort=False`` (CLI
``--keep-distortion``) writes the images as labelled, ``projected_location`` with distortion included and
the distortion under ``armsight.distortion``. A camera without distortion is exported unchanged either way
(images hard-linked, no resampling).

Our choices where DREAM has nothing to follow: keypoints are ``"base"`` then the joint names (dataset.json
order), base first; each keypoint has ``visibility`` (``visible``/``occluded``/``unknown``/``out_of_frame``,
in the exported image; ``unknown``: in frame, labelled without depth, occlusion not checked);
``objects[i].visibility`` is 1 when any keypoint is in frame and not known to be hidden (``visible``, or
``unknown`` in a frame labelled without depth), else 0 (NDDS gives a visible fraction; DREAM's loaders do
not read it); ``objects[i].occlusion_checked`` is the sample's flag (False: labelled without depth, the mask
is the whole rendered robot). Each frame's ``armsight`` key holds the sample as in samples.jsonl (metres,
pixels of the source image, visibility strings, ids), so nothing is lost.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import cv2
import numpy as np

from ..camera import CameraIntrinsics, in_image
from ..dataset import Dataset, Sample, atomic_folder, link_or_copy, write_image
from ..errors import InputError
from ..frame_labels import OUT_OF_FRAME, UNKNOWN, VISIBLE
from .keypoints import dataset_camera, sample_keypoints

CM_PER_M = 100.0
NO_PROJECTION_PX = [-999.99, -999.99]
PNG_FAST = [cv2.IMWRITE_PNG_COMPRESSION, 1]


def export_dream(dataset: Dataset, out: Path, overwrite: bool = False, undistort: bool = True) -> Path:
    """Write ``dataset`` as a DREAM/NDDS folder at ``out`` (atomically); returns ``out``.

    ``undistort``: for a camera with distortion, write undistorted (pinhole, K unchanged) images, masks and
    projections, as DREAM expects; False keeps the images and projections as labelled (distortion included).
    """
    out = Path(out)
    camera = dataset_camera(dataset)
    undistorter = Undistorter(camera) if undistort and camera.has_distortion else None
    robots = list(dataset.meta.get("robots") or {})
    with atomic_folder(out, overwrite=overwrite) as tmp:
        _write_json(tmp / "_camera_settings.json", camera_settings(camera, undistorted=undistorter is not None))
        _write_json(tmp / "_object_settings.json", object_settings(robots))
        for n, sample in enumerate(dataset.samples):
            name = f"{n:06d}"
            _write_json(tmp / f"{name}.json", frame_json(dataset, sample, undistorter))
            rgb = _source(dataset, sample.rgb)
            rgb_out = tmp / f"{name}.rgb{rgb.suffix or '.png'}"
            mask = _source(dataset, sample.mask)
            if undistorter is None:
                link_or_copy(rgb, rgb_out)
                link_or_copy(mask, tmp / f"{name}.cs.png")
            else:
                write_image(rgb_out, undistorter.linear(_read(rgb, camera)),
                            PNG_FAST if rgb_out.suffix.lower() == ".png" else None)
                write_image(tmp / f"{name}.cs.png", undistorter.nearest(_read(mask, camera)), PNG_FAST)
    return out


class Undistorter:
    """Resamples images of ``camera`` to the pinhole camera with the same K and no distortion."""

    def __init__(self, camera: CameraIntrinsics) -> None:
        self.source = camera
        self.camera = pinhole(camera)
        # float maps: exact sampling positions (CV_16SC2 would round them to 1/32 px)
        self.map_x, self.map_y = cv2.initUndistortRectifyMap(camera.K, camera.dist, None, self.camera.K,
                                                             (camera.width, camera.height), cv2.CV_32FC1)

    def _remap(self, image: np.ndarray, interpolation: int) -> np.ndarray:
        return cv2.remap(image, self.map_x, self.map_y, interpolation, borderMode=cv2.BORDER_CONSTANT,
                         borderValue=0)

    def linear(self, image: np.ndarray) -> np.ndarray:
        """Bilinear resampling (colour images); pixels with no source are 0."""
        return self._remap(image, cv2.INTER_LINEAR)

    def nearest(self, image: np.ndarray) -> np.ndarray:
        """Nearest-neighbour resampling (masks, depth: no mixed values); pixels with no source are 0."""
        return self._remap(image, cv2.INTER_NEAREST)


def pinhole(camera: CameraIntrinsics) -> CameraIntrinsics:
    """``camera`` with its K and size and no distortion (the undistorted export's camera)."""
    return CameraIntrinsics(camera.width, camera.height, camera.fx, camera.fy, camera.cx, camera.cy,
                            (0.0,) * 5)


def pinhole_projection(camera: CameraIntrinsics, point_m: list[float]) -> list[float] | None:
    """[u, v] = K @ point / z (no distortion), or None for a point behind the camera."""
    x, y, z = (float(c) for c in point_m)
    if not z > 1e-9:
        return None
    return [camera.fx * x / z + camera.cx, camera.fy * y / z + camera.cy]


def _read(path: Path, camera: CameraIntrinsics) -> np.ndarray:
    """An image as stored (channels, bit depth); InputError unless readable and of the camera's size."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("cannot read image", path=path)
    if image.shape[:2] != (camera.height, camera.width):
        raise InputError(f"image is {image.shape[1]}x{image.shape[0]} px, the dataset's camera "
                         f"{camera.width}x{camera.height}", path=path)
    return image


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


def camera_settings(camera: CameraIntrinsics, undistorted: bool = False) -> dict:
    """``_camera_settings.json``: intrinsics in px, horizontal field of view in degrees. ``undistorted``: the
    images are undistorted to K (zero distortion written; the source camera kept under ``armsight``)."""
    hfov = math.degrees(2.0 * math.atan(camera.width / (2.0 * camera.fx)))
    size = {"width": camera.width, "height": camera.height}
    extra = {"distortion": list(camera.distortion)}
    if undistorted:
        extra = {"distortion": [0.0] * 5, "undistorted": True, "source_camera": camera.to_json()}
    return {"camera_settings": [{
        "name": "camera", "horizontal_fov": hfov,
        "intrinsic_settings": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy, "s": 0,
                               "hfov": hfov, "resolution": dict(size)},
        "captured_image_size": size,
        "armsight": extra,
    }]}


def object_settings(robots: list[str]) -> dict:
    """``_object_settings.json``: one exported class per robot; masks mark the robot with 255."""
    return {"exported_object_classes": robots,
            "exported_objects": [{"class": r, "segmentation_class_id": 255} for r in robots]}


def frame_json(dataset: Dataset, sample: Sample, undistorter: Undistorter | None = None) -> dict:
    """One frame's JSON: the robot as an NDDS object (cm, camera frame), its joint state (rad) and the
    source sample (metres, px). With ``undistorter`` the projections and visibilities are those of the
    undistorted image."""
    keypoints = sample_keypoints(dataset, sample)
    if undistorter is not None:
        keypoints = [_undistorted_keypoint(undistorter.camera, kp) for kp in keypoints]
    obj = {
        "class": sample.robot,
        "visibility": int(any(kp["visibility"] in (VISIBLE, UNKNOWN) for kp in keypoints)),
        "occlusion_checked": bool(sample.occlusion_checked),
        "location": to_cm(sample.base_camera_m),
        "keypoints": [{"name": kp["name"], "location": to_cm(kp["camera_m"]),
                       "projected_location": list(kp["px"] or NO_PROJECTION_PX),
                       "visibility": kp["visibility"]} for kp in keypoints],
    }
    names = [kp["name"] for kp in keypoints[1:]]
    joints = [{"name": name, "position": float(q)} for name, q in zip(names, sample.q)]
    return {"camera_data": {"location_worldframe": [0.0, 0.0, 0.0],
                            "quaternion_xyzw_worldframe": [0.0, 0.0, 0.0, 1.0]},
            "objects": [obj],
            "sim_state": {"joints": joints},
            "armsight": sample.to_json()}


def _undistorted_keypoint(camera: CameraIntrinsics, kp: dict) -> dict:
    """``kp`` in the undistorted image: pinhole projection; in frame only if it was in the source image
    (else the undistorted pixel has no source data) and still is."""
    px = pinhole_projection(camera, kp["camera_m"])
    inside = px is not None and kp["visibility"] != OUT_OF_FRAME and bool(in_image(camera, np.array(px))[0])
    return dict(kp, px=px, visibility=kp["visibility"] if inside else OUT_OF_FRAME)
