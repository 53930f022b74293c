"""Training-time augmentation that keeps every label true: geometry (scale, shift, in-plane rotation, a crop
around the robot), background replacement through the mask, cut-out occluders and photometric jitter.

Geometry. Every warp is a new pinhole camera: the old one turned about its optical axis by R = R_z(theta)
(x towards y, so positive angles turn the image content clockwise on screen) with new intrinsics K'
(scaled focal lengths, any principal point). Pixels map as u' ~ K' R K^-1 u, a homography whose last row is
(0, 0, 1) because R turns about z: an affine warp. The 3D points turn with the camera (p' = R p, depth
unchanged), so projecting p' with K' gives the warped keypoint exactly.

Pixels follow OpenCV's convention (the centre of pixel (u, v) at integer u, v). cv2.warpAffine samples
destination pixel centres at integer coordinates, so the matrix that moves the keypoints is the matrix given
to warpAffine; a crop of columns u0..u0+w-1 resized to W columns has cx' = (cx - u0 + 0.5) W / w - 0.5, as
cv2.resize and ``CameraIntrinsics.scaled`` have it.

Lens distortion is kept, and the warp is exact on the distorted image: OpenCV distorts normalised
coordinates and applies K last, so a per-axis scale + shift of pixels is the same distortion with new fx,
fy, cx, cy. A rotation about the optical axis commutes with the radial terms (k1..k6 depend on r only) and
maps the tangential and thin-prism terms to the same terms with their coefficient vectors (p2, p1),
(s1, s3), (s2, s4) turned by theta, which ``rotated_distortion`` does. The sensor-tilt terms (tau_x, tau_y
of the 14-coefficient model) do not transform that way: rotating such a camera raises ValueError.

Order in ``augment_sample``: geometry, the robot's material (appearance.py: before the background, so the
feathered edge blends the new colour, not the render's), background, occluders, lighting (appearance.py: on
the whole composed scene), photometric (sensor effects on the whole image). All draws come from the one
``rng`` passed in, so (seed, epoch, index) seeding reproduces a sample exactly. ``AugmentConfig()`` keeps the
render's appearance (``NO_APPEARANCE``, the augmentation as it was); ``with_appearance(config, wide=True)``
turns on the wide randomisation.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Sequence

import cv2
import numpy as np

from armsight.labeler.camera import CameraIntrinsics, in_image
from armsight.labeler.dataset import Sample
from armsight.labeler.frame_labels import OCCLUDED, OUT_OF_FRAME, VISIBLE

from .appearance import (
    NO_APPEARANCE,
    AppearanceConfig,
    fit_background,
    photo_background,
    photo_backgrounds,
    recolour_robot,
    relight,
)

BACKGROUND_KINDS = ("noise", "stripes", "tiles", "blobs")


# ---------------------------------------------------------------- records

@dataclass
class TrainingSample:
    """One training image with its labels: RGB uint8 (H, W, 3), robot mask bool (H, W), the camera,
    keypoints (K, 2) px with NaN where unknown (base first, then joints), their camera-frame positions
    (K, 3) m, and per keypoint "visible", "occluded" or "out_of_frame"."""

    image: np.ndarray
    mask: np.ndarray
    camera: CameraIntrinsics
    keypoints_px: np.ndarray
    points_camera_m: np.ndarray
    visibility: list[str]


@dataclass
class AugmentedSample(TrainingSample):
    """A ``TrainingSample`` after augmentation, with the warp that made it: ``warp_px`` (3x3, original px
    -> augmented px) and ``R_augmented_original`` (points_augmented = R @ points_original)."""

    warp_px: np.ndarray = field(default_factory=lambda: np.eye(3))
    R_augmented_original: np.ndarray = field(default_factory=lambda: np.eye(3))


@dataclass(frozen=True)
class CameraWarp:
    """An exact change of camera: pixel warp (3x3 affine), the new camera, the camera rotation."""

    warp_px: np.ndarray
    camera: CameraIntrinsics
    R_augmented_original: np.ndarray


# ---------------------------------------------------------------- geometry: pure functions

def rotation_z(theta_rad: float) -> np.ndarray:
    """3x3 rotation about the camera's z (optical) axis, x towards y."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rotated_distortion(distortion: Sequence[float], theta_rad: float) -> tuple[float, ...]:
    """OpenCV distortion coefficients of the camera turned by ``theta_rad`` about its optical axis: radial
    terms unchanged, (p2, p1) and the thin-prism pairs (s1, s3), (s2, s4) rotated; ValueError for tilt."""
    d = np.asarray(distortion, dtype=float).copy()
    if theta_rad == 0.0 or not np.any(d):
        return tuple(float(x) for x in d)
    if len(d) == 14 and np.any(d[12:14] != 0.0):
        raise ValueError(f"cannot rotate a camera with sensor tilt (tau_x, tau_y) = {tuple(d[12:14])}: "
                         "the tilt terms do not rotate about the optical axis; undistort the images first")
    r2 = rotation_z(theta_rad)[:2, :2]
    pairs = [(3, 2)] + ([(8, 10), (9, 11)] if len(d) >= 12 else [])
    for i, j in pairs:
        d[[i, j]] = r2 @ d[[i, j]]
    return tuple(float(x) for x in d)


def camera_warp(camera: CameraIntrinsics, size: tuple[int, int], focal_scale: tuple[float, float],
                theta_rad: float, anchor_src_px: Sequence[float], anchor_dst_px: Sequence[float]) -> CameraWarp:
    """The warp to a camera of ``size`` = (width, height) with fx, fy times ``focal_scale``, turned by
    ``theta_rad`` about the optical axis, placed so that pixel ``anchor_src_px`` lands on ``anchor_dst_px``.

    warp_px = K' R K^-1; the new principal point follows from the anchor.
    """
    sx, sy = focal_scale
    if sx <= 0 or sy <= 0:
        raise ValueError(f"focal_scale must be positive, got {focal_scale}")
    R = rotation_z(theta_rad)
    K0 = np.diag([camera.fx * sx, camera.fy * sy, 1.0])         # K' without its principal point
    M = K0 @ R @ np.linalg.inv(camera.K)
    c = np.asarray(anchor_dst_px, float) - (M @ [*anchor_src_px, 1.0])[:2]
    M[:2, 2] += c
    M[2] = (0.0, 0.0, 1.0)                                       # exactly affine (R turns about z)
    new = CameraIntrinsics(int(size[0]), int(size[1]), camera.fx * sx, camera.fy * sy, float(c[0]),
                           float(c[1]), rotated_distortion(camera.distortion, theta_rad))
    return CameraWarp(M, new, R)


def crop_warp(camera: CameraIntrinsics, box_px: tuple[int, int, int, int], size: tuple[int, int]) -> CameraWarp:
    """Crop columns u0..u0+w-1, rows v0..v0+h-1 (``box_px`` = (u0, v0, w, h)) and resize to ``size``."""
    u0, v0, w, h = box_px
    if w <= 0 or h <= 0:
        raise ValueError(f"crop box must have a positive size, got {box_px}")
    sx, sy = size[0] / w, size[1] / h
    return camera_warp(camera, size, (sx, sy), 0.0, (u0 - 0.5, v0 - 0.5), (-0.5, -0.5))


def warp_points_px(warp_px: np.ndarray, uv_px: np.ndarray) -> np.ndarray:
    """(N, 2) pixels through a 3x3 affine warp; NaN stays NaN."""
    uv = np.asarray(uv_px, dtype=float).reshape(-1, 2)
    return uv @ warp_px[:2, :2].T + warp_px[:2, 2]


def _antialias(image: np.ndarray, warp_px: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Shrink ``image`` with INTER_AREA first where the warp shrinks an axis below 3/4 (bilinear alone
    aliases); returns the image and the warp from its pixels."""
    h, w = image.shape[:2]
    shrink = np.linalg.norm(warp_px[:2, :2], axis=0)            # destination px per source px, per axis
    if np.all(shrink >= 0.75):
        return image, warp_px
    w1, h1 = max(1, round(w * min(1.0, shrink[0]))), max(1, round(h * min(1.0, shrink[1])))
    small = cv2.resize(image, (w1, h1), interpolation=cv2.INTER_AREA)
    P = np.array([[w1 / w, 0.0, 0.5 * w1 / w - 0.5], [0.0, h1 / h, 0.5 * h1 / h - 0.5], [0.0, 0.0, 1.0]])
    return small, warp_px @ np.linalg.inv(P)


def warp_image(image: np.ndarray, warp_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Bilinear warp to ``size`` = (width, height); outside the source is black."""
    src, M = _antialias(image, warp_px)
    return cv2.warpAffine(src, M[:2], tuple(size), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT,
                          borderValue=0)


def warp_mask(mask: np.ndarray, warp_px: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Boolean mask warped bilinearly and thresholded at 0.5."""
    return warp_image(mask.astype(np.float32), warp_px, size) >= 0.5


def frame_visibility(camera: CameraIntrinsics, uv_px: np.ndarray, visibility: Sequence[str]) -> list[str]:
    """Visibility after a warp: "out_of_frame" where a keypoint is off the image, unknown (NaN) or was out of
    frame (its content is not in the source image); otherwise unchanged."""
    inside = in_image(camera, uv_px)
    return [OUT_OF_FRAME if (not ok or v == OUT_OF_FRAME) else v for ok, v in zip(inside, visibility)]


def apply_camera_warp(sample: TrainingSample, cw: CameraWarp) -> AugmentedSample:
    """Warp image, mask, keypoints and 3D points of ``sample`` consistently with ``cw``."""
    size = (cw.camera.width, cw.camera.height)
    uv = warp_points_px(cw.warp_px, sample.keypoints_px)
    pts = np.asarray(sample.points_camera_m, dtype=float).reshape(-1, 3) @ cw.R_augmented_original.T
    return AugmentedSample(warp_image(sample.image, cw.warp_px, size), warp_mask(sample.mask, cw.warp_px, size),
                           cw.camera, uv, pts, frame_visibility(cw.camera, uv, sample.visibility),
                           cw.warp_px.copy(), cw.R_augmented_original.copy())


def mask_box_px(mask: np.ndarray) -> tuple[int, int, int, int] | None:
    """(u0, v0, w, h) of the mask's bounding box in pixels, None for an empty mask."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        return None
    return int(us.min()), int(vs.min()), int(us.max() - us.min() + 1), int(vs.max() - vs.min() + 1)


# ---------------------------------------------------------------- geometry: the random draw

def _check_range(name: str, lo_hi: tuple[float, float], low: float | None = None) -> None:
    lo, hi = lo_hi
    if not lo <= hi or (low is not None and lo <= low):
        raise ValueError(f"{name} must be (low, high) with low <= high" + (f" and low > {low}" if low is not None
                                                                              else "") + f", got {lo_hi}")


def _check_probabilities(obj) -> None:
    for name, value in vars(obj).items():
        if name.endswith("probability") and not 0.0 <= value <= 1.0:
            raise ValueError(f"{name} must be in 0..1, got {value}")


@dataclass(frozen=True)
class GeometricAugment:
    """Random exact camera change: the whole image resized to ``output_size`` (width, height; None keeps
    the input size), then with its probability each of a zoom about the principal point (``scale_range``,
    drawn log-uniform), a shift (up to ``shift_fraction`` of the output size) and a turn about the optical
    axis (``rotation_range_deg``). With ``crop_probability`` a crop around the mask's bounding box replaces
    zoom and shift: the box's larger side, as it lands after the turn, fills a fraction drawn from
    ``crop_fill_range`` of the output, its centre jittered by up to ``crop_jitter`` of the free margin."""

    output_size: tuple[int, int] | None = None
    scale_range: tuple[float, float] = (0.8, 1.25)
    scale_probability: float = 0.5
    shift_fraction: float = 0.1
    shift_probability: float = 0.5
    rotation_range_deg: tuple[float, float] = (-15.0, 15.0)
    rotation_probability: float = 0.3
    crop_probability: float = 0.0
    crop_fill_range: tuple[float, float] = (0.6, 0.9)
    crop_jitter: float = 0.5

    def __post_init__(self):
        _check_range("scale_range", self.scale_range, 0.0)
        _check_range("rotation_range_deg", self.rotation_range_deg)
        _check_range("crop_fill_range", self.crop_fill_range, 0.0)
        _check_probabilities(self)
        if self.shift_fraction < 0 or not 0.0 <= self.crop_jitter <= 1.0:
            raise ValueError(f"shift_fraction must be >= 0 and crop_jitter in 0..1, got {self.shift_fraction}, "
                             f"{self.crop_jitter}")
        if self.output_size is not None and (len(self.output_size) != 2 or min(self.output_size) <= 0):
            raise ValueError(f"output_size must be (width, height) > 0, got {self.output_size}")

    def draw(self, camera: CameraIntrinsics, mask: np.ndarray, rng: np.random.Generator) -> CameraWarp:
        """Draw one warp for an image of ``camera``'s size with robot ``mask``."""
        w_out, h_out = self.output_size or (camera.width, camera.height)
        base = (w_out / camera.width, h_out / camera.height)
        theta = (np.deg2rad(rng.uniform(*self.rotation_range_deg))
                 if rng.random() < self.rotation_probability else 0.0)
        box = mask_box_px(mask) if rng.random() < self.crop_probability else None
        if box is not None:
            return self._crop(camera, (w_out, h_out), base, theta, box, rng)
        scale = (float(np.exp(rng.uniform(*np.log(self.scale_range))))
                 if rng.random() < self.scale_probability else 1.0)
        shift = (rng.uniform(-self.shift_fraction, self.shift_fraction, 2) * (w_out, h_out)
                 if rng.random() < self.shift_probability else np.zeros(2))
        src = (camera.cx, camera.cy)
        dst = np.array([(camera.cx + 0.5) * base[0] - 0.5, (camera.cy + 0.5) * base[1] - 0.5]) + shift
        return camera_warp(camera, (w_out, h_out), (scale * base[0], scale * base[1]), theta, src, dst)

    def _crop(self, camera, size, base, theta, box, rng) -> CameraWarp:
        u0, v0, w, h = box
        corners = np.array([[u0 - 0.5, v0 - 0.5], [u0 + w - 0.5, v0 - 0.5], [u0 - 0.5, v0 + h - 0.5],
                            [u0 + w - 0.5, v0 + h - 0.5]])
        unit = camera_warp(camera, size, base, theta, (0.0, 0.0), (0.0, 0.0))
        landed = warp_points_px(unit.warp_px, corners)
        extent = np.maximum(landed.max(0) - landed.min(0), 1e-9)
        fill = rng.uniform(*self.crop_fill_range)
        scale = fill * float(np.min(np.asarray(size) / extent))
        margin = np.maximum(np.asarray(size) - scale * extent, 0.0) / 2
        dst = (np.asarray(size) - 1) / 2 + rng.uniform(-1, 1, 2) * self.crop_jitter * margin
        src = (u0 + (w - 1) / 2, v0 + (h - 1) / 2)
        return camera_warp(camera, size, (scale * base[0], scale * base[1]), theta, src, dst)

    def __call__(self, sample: TrainingSample, rng: np.random.Generator) -> AugmentedSample:
        """Draw a warp and apply it to image, mask, keypoints, 3D points, camera and visibility."""
        return apply_camera_warp(sample, self.draw(sample.camera, sample.mask, rng))


# ---------------------------------------------------------------- backgrounds


def _value_noise(rng, size) -> np.ndarray:
    w, h = size
    out = np.zeros((h, w, 3), np.float32)
    for octave in range(4):
        cells = 2 + 3 * 2 ** octave
        grid = rng.random((cells, cells, 3)).astype(np.float32)
        out += cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC) * 0.5 ** octave
    out = (out - out.min()) / max(float(np.ptp(out)), 1e-6)
    lo, hi = rng.uniform(0, 255, (2, 3)).astype(np.float32)
    return lo + out * (hi - lo)


def _stripes(rng, size) -> np.ndarray:
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    a = rng.uniform(0, np.pi)
    phase = (u * np.cos(a) + v * np.sin(a)) / rng.uniform(6, max(8, min(w, h) / 4)) * 2 * np.pi
    t = 0.5 + 0.5 * np.sin(phase)
    if rng.random() < 0.5:
        t = (t > 0.5).astype(np.float32)
    c0, c1 = rng.uniform(0, 255, (2, 3)).astype(np.float32)
    return c0 + t[..., None] * (c1 - c0)


def _tiles(rng, size) -> np.ndarray:
    w, h = size
    cell = int(rng.integers(max(4, min(w, h) // 16), max(6, min(w, h) // 3)))
    palette = rng.uniform(0, 255, (int(rng.integers(2, 6)), 3)).astype(np.float32)
    grid = palette[rng.integers(0, len(palette), (h // cell + 2, w // cell + 2))]
    big = cv2.resize(grid, ((w // cell + 2) * cell, (h // cell + 2) * cell), interpolation=cv2.INTER_NEAREST)
    du, dv = rng.integers(0, cell, 2)
    out = big[dv:dv + h, du:du + w].copy()
    if rng.random() < 0.5:                                       # grout lines
        grout = rng.uniform(0, 255, 3).astype(np.float32)
        out[(np.arange(h) + dv) % cell == 0] = grout
        out[:, (np.arange(w) + du) % cell == 0] = grout
    return out


def _blobs(rng, size) -> np.ndarray:
    w, h = size
    out = np.empty((h, w, 3), np.float32)
    out[:] = rng.uniform(0, 255, 3)
    for _ in range(int(rng.integers(5, 25))):
        colour = tuple(float(c) for c in rng.uniform(0, 255, 3))
        centre = (int(rng.integers(0, w)), int(rng.integers(0, h)))
        if rng.random() < 0.5:
            axes = (int(rng.integers(2, max(3, w // 3))), int(rng.integers(2, max(3, h // 3))))
            cv2.ellipse(out, centre, axes, float(rng.uniform(0, 180)), 0, 360, colour, -1)
        else:
            corner = (int(rng.integers(0, w)), int(rng.integers(0, h)))
            cv2.rectangle(out, centre, corner, colour, -1)
    return cv2.GaussianBlur(out, (0, 0), float(rng.uniform(1.0, max(1.5, min(w, h) / 40))))


_MAKERS = {"noise": _value_noise, "stripes": _stripes, "tiles": _tiles, "blobs": _blobs}


def random_background(rng: np.random.Generator, size: tuple[int, int], images: Sequence[np.ndarray] = (),
                      kind: str | None = None, image_probability: float = 0.5) -> np.ndarray:
    """(height, width, 3) uint8 background for ``size`` = (width, height): one of ``images`` (with
    ``image_probability``, fitted by ``fit_background``) or a procedural ``kind`` ("noise", "stripes",
    "tiles", "blobs"; random when None), with faint sensor-like noise."""
    if kind is None and len(images) and rng.random() < image_probability:
        return fit_background(images[int(rng.integers(0, len(images)))], size, rng)
    kind = kind or BACKGROUND_KINDS[int(rng.integers(0, len(BACKGROUND_KINDS)))]
    if kind not in _MAKERS:
        raise ValueError(f"unknown background kind '{kind}'; valid: {', '.join(BACKGROUND_KINDS)}")
    out = _MAKERS[kind](rng, size) + rng.normal(0.0, 2.0, (size[1], size[0], 3)).astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


def feather_alpha(mask: np.ndarray, feather_px: float) -> np.ndarray:
    """(H, W) float32 alpha: the mask blurred with a Gaussian of sigma ``feather_px`` (0: the mask itself).
    Pixels more than 4 sigma inside the mask keep alpha 1."""
    alpha = mask.astype(np.float32)
    return cv2.GaussianBlur(alpha, (0, 0), feather_px) if feather_px > 0 else alpha


def replace_background(image: np.ndarray, mask: np.ndarray, background_rgb: np.ndarray,
                       rng: np.random.Generator, feather_px: float = 0.7) -> np.ndarray:
    """The robot (``mask``) of ``image`` over ``background_rgb`` (fitted to the image by ``fit_background``),
    with a feathered edge; robot pixels deeper than 4 * feather_px stay unchanged."""
    h, w = mask.shape
    bg = fit_background(background_rgb, (w, h), rng) if background_rgb.shape[:2] != (h, w) else background_rgb
    alpha = feather_alpha(mask, feather_px)[..., None]
    out = alpha * image.astype(np.float32) + (1.0 - alpha) * bg.astype(np.float32)
    return np.clip(np.rint(out), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- occluders

@dataclass(frozen=True)
class OccluderConfig:
    """0..``max_count`` polygons or rectangles, side a fraction ``size_range`` of the image's shorter side,
    centred on a robot pixel with ``near_robot_probability``, textured with ``textured_probability``."""

    max_count: int = 3
    size_range: tuple[float, float] = (0.1, 0.35)
    near_robot_probability: float = 0.7
    textured_probability: float = 0.5

    def __post_init__(self):
        _check_range("size_range", self.size_range, 0.0)
        _check_probabilities(self)
        if self.max_count < 0:
            raise ValueError(f"max_count must be >= 0, got {self.max_count}")


@dataclass
class Occluded:
    """Image with occluders drawn in, the robot mask less the covered pixels, updated visibility, and
    ``covered`` (H, W) bool, the occluders' pixels."""

    image: np.ndarray
    mask: np.ndarray
    visibility: list[str]
    covered: np.ndarray


def _occluder_polygon(rng, centre, side) -> np.ndarray:
    if rng.random() < 0.5:                                       # rotated rectangle
        dims = side * rng.uniform(0.3, 1.0, 2)
        return cv2.boxPoints((tuple(centre), tuple(dims), float(rng.uniform(0, 180))))
    n = int(rng.integers(3, 9))                                  # star-shaped polygon
    angles = np.sort(rng.uniform(0, 2 * np.pi, n))
    radii = side / 2 * rng.uniform(0.4, 1.0, n)
    return centre + np.stack([radii * np.cos(angles), radii * np.sin(angles)], axis=1)


def covered_visibility(uv_px: np.ndarray, visibility: Sequence[str], covered: np.ndarray) -> list[str]:
    """Visibility after occluders: "occluded" for in-image keypoints whose pixel is ``covered``."""
    h, w = covered.shape
    out = list(visibility)
    for k, (u, v) in enumerate(np.asarray(uv_px, dtype=float).reshape(-1, 2)):
        if out[k] == OUT_OF_FRAME or not np.isfinite(u) or not np.isfinite(v):
            continue
        iu, iv = int(np.floor(u + 0.5)), int(np.floor(v + 0.5))
        if 0 <= iu < w and 0 <= iv < h and covered[iv, iu]:
            out[k] = OCCLUDED
    return out


def cutout_occluders(image: np.ndarray, mask: np.ndarray, keypoints_px: np.ndarray, visibility: Sequence[str],
                     rng: np.random.Generator, config: OccluderConfig = OccluderConfig(),
                     count: int | None = None) -> Occluded:
    """Draw ``count`` (default: 0..max_count, drawn) solid or textured occluders over ``image``."""
    h, w = mask.shape
    n = int(rng.integers(0, config.max_count + 1)) if count is None else count
    out = image.copy()
    covered = np.zeros((h, w), bool)
    robot_v, robot_u = np.nonzero(mask)
    for _ in range(n):
        side = rng.uniform(*config.size_range) * min(w, h)
        if len(robot_u) and rng.random() < config.near_robot_probability:
            i = int(rng.integers(0, len(robot_u)))
            centre = np.array([robot_u[i], robot_v[i]], float)
        else:
            centre = rng.uniform((0, 0), (w - 1, h - 1))
        polygon = np.rint(_occluder_polygon(rng, centre, side)).astype(np.int32)
        shape = np.zeros((h, w), np.uint8)
        cv2.fillPoly(shape, [polygon], 1)
        here = shape.astype(bool)
        if not here.any():
            continue
        if rng.random() < config.textured_probability:
            vs, us = np.nonzero(here)
            box = (slice(vs.min(), vs.max() + 1), slice(us.min(), us.max() + 1))
            patch = random_background(rng, (int(us.max() - us.min() + 1), int(vs.max() - vs.min() + 1)))
            out[box][here[box]] = patch[here[box]]
        else:
            out[here] = rng.integers(0, 256, 3, dtype=np.uint8)
        covered |= here
    return Occluded(out, mask & ~covered, covered_visibility(keypoints_px, visibility, covered), covered)


# ---------------------------------------------------------------- photometric

@dataclass(frozen=True)
class PhotometricConfig:
    """Jitter magnitudes: brightness, contrast, saturation as 1 +- factor; hue shift +- ``hue_deg``; gamma
    drawn log-uniform in ``gamma_range``; blur, noise (std up to ``noise_std_max`` of full scale, half of it
    signal-dependent shot noise) and a JPEG round trip each with its probability."""

    brightness: float = 0.25
    contrast: float = 0.25
    saturation: float = 0.25
    hue_deg: float = 8.0
    gamma_range: tuple[float, float] = (0.8, 1.25)
    blur_probability: float = 0.3
    blur_sigma_px_range: tuple[float, float] = (0.5, 1.2)
    noise_probability: float = 0.5
    noise_std_max: float = 0.03
    jpeg_probability: float = 0.3
    jpeg_quality_range: tuple[int, int] = (40, 95)

    def __post_init__(self):
        _check_range("gamma_range", self.gamma_range, 0.0)
        _check_range("blur_sigma_px_range", self.blur_sigma_px_range, 0.0)
        _check_range("jpeg_quality_range", self.jpeg_quality_range)
        _check_probabilities(self)


# Wider jitter for the wide appearance: real webcams and phones swing exposure and contrast more than renders,
# dim labs are noisier, and streamed video is compressed harder.
WIDE_PHOTOMETRIC = PhotometricConfig(brightness=0.35, contrast=0.35, saturation=0.4, hue_deg=10.0,
                                     gamma_range=(0.7, 1.4), blur_probability=0.35, blur_sigma_px_range=(0.5, 1.6),
                                     noise_probability=0.6, noise_std_max=0.04, jpeg_probability=0.4,
                                     jpeg_quality_range=(30, 95))

NO_PHOTOMETRIC = PhotometricConfig(brightness=0.0, contrast=0.0, saturation=0.0, hue_deg=0.0, gamma_range=(1.0, 1.0),
                                   blur_probability=0.0, noise_probability=0.0, jpeg_probability=0.0)


def jpeg_round_trip(image: np.ndarray, quality: int) -> np.ndarray:
    """RGB uint8 image encoded to JPEG at ``quality`` and decoded."""
    ok, data = cv2.imencode(".jpg", cv2.cvtColor(image, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for an image of shape {image.shape}")
    return cv2.cvtColor(cv2.imdecode(data, cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)


def photometric(image: np.ndarray, rng: np.random.Generator, config: PhotometricConfig = PhotometricConfig()
                ) -> np.ndarray:
    """RGB uint8 image -> jittered copy (colour, gamma, blur, noise, JPEG), uint8."""
    c = config
    x = image.astype(np.float32) / 255.0
    x = x * rng.uniform(1 - c.brightness, 1 + c.brightness)
    mean = float(x.mean())
    x = (x - mean) * rng.uniform(1 - c.contrast, 1 + c.contrast) + mean
    grey = (x @ np.array([0.299, 0.587, 0.114], np.float32))[..., None]
    x = np.clip((x - grey) * rng.uniform(1 - c.saturation, 1 + c.saturation) + grey, 0.0, 1.0)
    hue = rng.uniform(-c.hue_deg, c.hue_deg)
    if hue != 0.0:
        hsv = cv2.cvtColor(x, cv2.COLOR_RGB2HSV)                 # float: H in degrees 0..360
        hsv[..., 0] = np.mod(hsv[..., 0] + hue, 360.0)
        x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
    x = cv2.pow(np.clip(x, 0.0, 1.0).astype(np.float32), float(np.exp(rng.uniform(*np.log(c.gamma_range)))))
    if rng.random() < c.blur_probability:
        x = cv2.GaussianBlur(x, (0, 0), float(rng.uniform(*c.blur_sigma_px_range)))
    if rng.random() < c.noise_probability:
        std = rng.uniform(0.0, c.noise_std_max)
        # read noise (std/2) plus shot noise (std/2 * sqrt(x)): one Gaussian of their summed variance,
        # drawn in float32 (a float64 draw per component was most of a training step's augmentation)
        sigma = np.sqrt(1.0 + np.clip(x, 0.0, 1.0)) * np.float32(std / 2)
        x = x + rng.standard_normal(x.shape, dtype=np.float32) * sigma
    out = np.clip(np.rint(x * 255.0), 0, 255).astype(np.uint8)
    if rng.random() < c.jpeg_probability:
        out = jpeg_round_trip(out, int(rng.integers(c.jpeg_quality_range[0], c.jpeg_quality_range[1] + 1)))
    return out


# ---------------------------------------------------------------- the entry point

@dataclass(frozen=True)
class AugmentConfig:
    """The whole augmentation: geometry, the robot's material (``appearance``), background (with
    ``background_probability``; a photograph with ``appearance.photo_background_probability`` when no
    backgrounds are passed), occluders (with ``occluder_probability``), lighting (``appearance``), then
    photometric jitter."""

    geometric: GeometricAugment = GeometricAugment()
    background_probability: float = 0.5
    feather_px: float = 0.7
    occluder_probability: float = 0.3
    occluders: OccluderConfig = OccluderConfig()
    photometric: PhotometricConfig = PhotometricConfig()
    appearance: AppearanceConfig = NO_APPEARANCE

    def __post_init__(self):
        _check_probabilities(self)
        if not isinstance(self.appearance, AppearanceConfig):
            raise TypeError(f"appearance must be an AppearanceConfig, got {type(self.appearance).__name__}")


def with_appearance(config: AugmentConfig, wide: bool) -> AugmentConfig:
    """``config`` with the wide appearance randomisation (``AppearanceConfig()`` and ``WIDE_PHOTOMETRIC``) when
    ``wide``, else with the render's appearance (``NO_APPEARANCE``; its photometric jitter kept): on an
    ``AugmentConfig()``-based config that is the augmentation as it was before appearance.py."""
    if wide:
        return replace(config, appearance=AppearanceConfig(), photometric=WIDE_PHOTOMETRIC)
    return replace(config, appearance=NO_APPEARANCE)


def augment_sample(sample: TrainingSample, rng: np.random.Generator, config: AugmentConfig = AugmentConfig(),
                   backgrounds: Sequence[np.ndarray] = ()) -> AugmentedSample:
    """Augment one sample: exact camera change, the robot's material, new background (procedural, one of
    ``backgrounds`` or a photograph), cut-out occluders, lighting, photometric jitter. Seed ``rng`` with
    (seed, epoch, index) to reproduce it; labels change only by the warp and the occluders."""
    look = config.appearance
    out = config.geometric(sample, rng)
    out = replace(out, image=recolour_robot(out.image, out.mask, rng, look))
    h, w = out.mask.shape
    if rng.random() < config.background_probability:
        if not len(backgrounds) and look.photo_background_probability > 0 and \
                rng.random() < look.photo_background_probability:
            bg = photo_background(rng, (w, h), photo_backgrounds(), look.background_blur_probability)
        else:
            bg = random_background(rng, (w, h), backgrounds)
        out = replace(out, image=replace_background(out.image, out.mask, bg, rng, config.feather_px))
    if rng.random() < config.occluder_probability:
        occ = cutout_occluders(out.image, out.mask, out.keypoints_px, out.visibility, rng, config.occluders)
        out = replace(out, image=occ.image, mask=occ.mask, visibility=occ.visibility)
    out = replace(out, image=relight(out.image, rng, look))
    return replace(out, image=photometric(out.image, rng, config.photometric))


def training_sample_of(image: np.ndarray, mask: np.ndarray, camera: CameraIntrinsics, sample) -> TrainingSample:
    """A ``TrainingSample`` from a labelled dataset's ``labeler.dataset.Sample`` and its loaded rgb and mask
    (at the camera's size): base first, then joints; NaN pixels for out-of-frame or unlabelled points."""
    n = len(sample.joints_camera_m)
    vis = list(sample.joint_visibility or [])
    visibility = [sample.base_visibility or VISIBLE] + [vis[j] if j < len(vis) else VISIBLE for j in range(n)]
    points = np.vstack([np.reshape(sample.base_camera_m, (1, 3)), np.reshape(sample.joints_camera_m, (n, 3))])
    return TrainingSample(image, mask.astype(bool), camera, keypoints_px_of(sample), points.astype(float),
                          visibility)


def keypoints_px_of(sample: Sample) -> np.ndarray:
    """(1 + J, 2) labelled pixels, base then joints; NaN where out of frame or not labelled (``unknown``
    points are in frame: their pixels are kept)."""
    n = len(sample.joints_camera_m)
    out = np.full((1 + n, 2), np.nan)
    vis = list(sample.joint_visibility or [])
    rows = [(sample.base_px, sample.base_visibility)] + [
        (sample.joints_px[j] if j < len(sample.joints_px or []) else None, vis[j] if j < len(vis) else VISIBLE)
        for j in range(n)]
    for k, (px, visibility) in enumerate(rows):
        if visibility != OUT_OF_FRAME and px is not None and len(px) == 2 and all(v is not None for v in px):
            out[k] = px
    return out
