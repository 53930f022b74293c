"""Appearance randomisation of a composed training image; the labels stay as they are (no pixel moves: mask,
keypoints, 3D points and camera are untouched).

The network trains on renders of the robot in its mesh colours, but a real arm is white with black joints
(Franka), light grey with blue or dark grey caps (UR), orange and grey (KUKA), lit by windows and office lamps.
Three draws widen what a training image can look like, so that a real photo falls inside it:

- material (``recolour_robot``): the robot's pixels (mask True) get a new base colour, a real robot colour
  (``ROBOT_PALETTE``, jittered) or a random one, times the render's shading (its luminance over the robot's
  bright end). Optionally a second tone, split along the render's main colour axis (so by its parts) or by a
  smooth random field; a gloss term on the brightest shading; a faint texture.
- lighting (``relight``): one smooth per-pixel RGB gain over the whole image: a directional gradient, a
  bright window or hard office-light blob (tinted), a cast-shadow band or edge, vignetting, white balance and
  low-frequency chroma blotches. It is drawn at a quarter of the resolution and resized (smooth, cheap).
  Sensor noise, blur, JPEG and colour jitter stay in ``augment.photometric``, applied after this.
- backgrounds (``photo_backgrounds``, ``photo_background``): the photographs that scikit-image's wheel ships
  in ``skimage/data`` (read from disk, never downloaded; licences in ``PHOTO_LICENCES``), cropped, zoomed,
  mirrored, colour-shifted and maybe defocused.

Images are RGB uint8 (H, W, 3). Colours are RGB floats 0..1 of the sRGB values; colour times shading is taken
on them directly (no linearisation: this is randomisation, not rendering). A probability of 0 draws nothing
from ``rng``, so ``NO_APPEARANCE`` leaves the image and the random stream as they were.
"""

from __future__ import annotations

import functools
import importlib.util
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

LUMA = np.array([0.299, 0.587, 0.114], np.float32)

# Base colours of real arms (sRGB 0..1). "metallic" is drawn with strong gloss and contrast.
ROBOT_PALETTE: tuple[tuple[str, tuple[float, float, float]], ...] = (
    ("white", (0.93, 0.93, 0.91)),          # Franka, iiwa body, xArm, Doosan
    ("light_grey", (0.74, 0.75, 0.77)),     # UR links
    ("dark_grey", (0.27, 0.28, 0.30)),      # UR e-series caps, Kinova
    ("black", (0.06, 0.06, 0.07)),          # Franka joints
    ("kuka_orange", (0.97, 0.42, 0.04)),
    ("ur_blue", (0.33, 0.62, 0.86)),        # UR CB3 caps
    ("fanuc_yellow", (0.97, 0.80, 0.06)),
    ("metallic", (0.66, 0.67, 0.69)),       # bare aluminium or steel
)

_MIDDLEBURY = ("Middlebury 2014 stereo (Scharstein et al., GCPR 2014): permission to use and publish granted, "
               "citation requested")
# Photographs in scikit-image 0.26.0's skimage/data, with the licence its data docstrings state. Left out: the
# images stated under no licence (moon, page), drawings and microscopy or fundus images that look like no room.
PHOTO_LICENCES: dict[str, str] = {
    "motorcycle_left.png": _MIDDLEBURY,      # a workshop: the indoor scene
    "motorcycle_right.png": _MIDDLEBURY,
    "clock_motion.png": "public domain (Stefan van der Walt)",
    "coffee.png": "CC0 (Rachel Michetti)",
    "chelsea.png": "CC0 (Stefan van der Walt)",
    "astronaut.png": "public domain (NASA)",
    "camera.png": "CC0 (Lav Varshney)",
    "rocket.jpg": "public domain (SpaceX)",
    "coins.png": "no known copyright restrictions (Brooklyn Museum)",
    "text.png": "public domain (Wikipedia, File:Corner.png)",
    "brick.png": "CC0 (CC0Textures Bricks25)",
    "gravel.png": "CC0 (CC0Textures Gravel04)",
    "grass.png": "CC0 (DeviantArt, linolafett)",
    "hubble_deep_field.jpg": "public domain (NASA)",
    "ihc.png": "no known copyright restrictions",
}


# ---------------------------------------------------------------- configuration

@dataclass(frozen=True)
class AppearanceConfig:
    """What the appearance draws may do; the defaults are the wide randomisation, ``NO_APPEARANCE`` none.
    Probabilities are per image, gains are factors on pixel values, fractions are of the image's half-diagonal.

    Material: with ``material_probability`` the robot is recoloured (else it keeps the render's colours); each
    tone is random with ``random_colour_probability``, else a ``ROBOT_PALETTE`` colour; a second tone with
    ``two_tone_probability``; the shading raised to a power in ``shading_gamma_range``; gloss adding up to a
    strength in ``gloss_range`` with ``gloss_probability``; a texture of relative amplitude up to
    ``texture_amplitude_max`` with ``texture_probability``.

    Lighting, each with its probability: a gain gradient 1 +- a (a in ``gradient_range``); a light blob gaining
    ``light_blob_gain_range``; a shadow band or edge losing ``shadow_range``; vignetting losing
    ``vignette_range`` at the corners; white balance, log red/blue gains +-``white_balance_max`` (green/magenta
    a third of it); chroma blotches of std up to ``chroma_noise_max``; metered exposure, the lit image's mean
    luminance brought to a fraction ``exposure_target_range`` of full scale (gain 0.5..3), as a camera's auto
    exposure would (renders are darker than most real photos).

    Backgrounds: when the caller passes none, a replaced background is a photograph with
    ``photo_background_probability``, defocused with ``background_blur_probability``.
    """

    material_probability: float = 0.75
    random_colour_probability: float = 0.25
    two_tone_probability: float = 0.6
    shading_gamma_range: tuple[float, float] = (0.7, 1.5)
    gloss_probability: float = 0.5
    gloss_range: tuple[float, float] = (0.1, 0.6)
    texture_probability: float = 0.3
    texture_amplitude_max: float = 0.08
    gradient_probability: float = 0.6
    gradient_range: tuple[float, float] = (0.1, 0.6)
    light_blob_probability: float = 0.4
    light_blob_gain_range: tuple[float, float] = (0.3, 1.5)
    shadow_probability: float = 0.3
    shadow_range: tuple[float, float] = (0.3, 0.75)
    vignette_probability: float = 0.4
    vignette_range: tuple[float, float] = (0.1, 0.5)
    white_balance_probability: float = 0.6
    white_balance_max: float = 0.25
    chroma_noise_probability: float = 0.3
    chroma_noise_max: float = 0.05
    exposure_probability: float = 0.5
    exposure_target_range: tuple[float, float] = (0.3, 0.6)
    photo_background_probability: float = 0.6
    background_blur_probability: float = 0.3

    def __post_init__(self):
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name.endswith("probability") and not 0.0 <= value <= 1.0:
                raise ValueError(f"{f.name} must be in 0..1, got {value}")
            if f.name.endswith("_range") and (len(value) != 2 or not 0.0 <= value[0] <= value[1]):
                raise ValueError(f"{f.name} must be (low, high) with 0 <= low <= high, got {value}")
            if f.name.endswith("_max") and value < 0.0:
                raise ValueError(f"{f.name} must be >= 0, got {value}")
        if self.vignette_range[1] >= 1.0 or self.shadow_range[1] >= 1.0:
            raise ValueError(f"vignette_range and shadow_range must stay below 1 (a loss of all light), got "
                             f"{self.vignette_range}, {self.shadow_range}")
        if not (0.0 < self.exposure_target_range[0] and self.exposure_target_range[1] <= 1.0):
            raise ValueError(f"exposure_target_range must lie in (0, 1] (of full scale), got "
                             f"{self.exposure_target_range}")


NO_APPEARANCE = AppearanceConfig(**{f.name: 0.0 for f in fields(AppearanceConfig) if f.name.endswith("probability")})


def _chance(rng: np.random.Generator, probability: float) -> bool:
    """True with ``probability``; draws nothing when it is 0."""
    return probability > 0.0 and rng.random() < probability


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


# ---------------------------------------------------------------- material

def draw_tone(rng: np.random.Generator, random_probability: float) -> tuple[np.ndarray, bool]:
    """One base colour (3,) float32 sRGB 0..1 and whether it is metallic: random (HSV) with
    ``random_probability``, else a ``ROBOT_PALETTE`` colour with brightness and per-channel jitter."""
    if _chance(rng, random_probability):
        hsv = np.array([[[rng.uniform(0, 360), rng.uniform(0, 1), rng.uniform(0.1, 1.0)]]], np.float32)
        return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB).reshape(3), False
    name, rgb = ROBOT_PALETTE[int(rng.integers(0, len(ROBOT_PALETTE)))]
    jitter = rng.uniform(0.85, 1.08) * np.exp(rng.normal(0.0, 0.04, 3))
    return np.clip(np.asarray(rgb) * jitter, 0.0, 1.0).astype(np.float32), name == "metallic"


def normalised_shading(rgb: np.ndarray, inside: np.ndarray) -> np.ndarray:
    """(h, w) float32 shading: luminance of ``rgb`` (h, w, 3; 0..1) over its 95th percentile on the robot
    pixels ``inside``, clipped to 0..1.25 (highlights above the bright end kept a little)."""
    luma = rgb @ LUMA
    ref = float(np.quantile(luma[inside], 0.95))
    return np.clip(luma / max(ref, 0.02), 0.0, 1.25)


def colour_axis_split(rgb: np.ndarray, inside: np.ndarray, quantile: float, softness: float,
                      min_std: float = 0.03) -> np.ndarray | None:
    """(h, w) float32 weight of the second tone: the render's colours (smoothed over ~2 px, so sensor noise
    does not speckle the split) projected on their main axis over the robot pixels, above their ``quantile``,
    with a sigmoid edge ``softness`` standard deviations wide. The render's parts differ in colour (caps,
    links), so this tends to split the robot by its parts. None when the colours spread less than ``min_std``
    along that axis (a one-colour render: the split would follow noise)."""
    smooth = cv2.GaussianBlur(rgb, (0, 0), 2.0)
    x = smooth[inside]
    mean = x.mean(axis=0)
    axis = np.linalg.eigh(np.cov(x.T) + 1e-9 * np.eye(3))[1][:, -1].astype(np.float32)
    score = (smooth - mean) @ axis
    if float(score[inside].std()) < min_std:
        return None
    return _sigmoid_split(score, inside, quantile, softness)


def field_split(rng: np.random.Generator, shape: tuple[int, int], inside: np.ndarray, quantile: float,
                softness: float) -> np.ndarray:
    """(h, w) float32 weight of the second tone: a smooth random field (2..5 cells a side, bicubic) above its
    ``quantile`` over the robot pixels, so that spatially separate parts differ."""
    h, w = shape
    cells = rng.integers(2, 6, 2)
    grid = rng.random((int(cells[0]), int(cells[1]))).astype(np.float32)
    score = cv2.resize(grid, (w, h), interpolation=cv2.INTER_CUBIC)
    return _sigmoid_split(score, inside, quantile, softness)


def _sigmoid_split(score: np.ndarray, inside: np.ndarray, quantile: float, softness: float) -> np.ndarray:
    values = score[inside]
    threshold = float(np.quantile(values, quantile))
    scale = max(float(values.std()) * softness, 1e-6)
    return (1.0 / (1.0 + np.exp(-np.clip((score - threshold) / scale, -30, 30)))).astype(np.float32)


def smooth_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: int) -> np.ndarray:
    """(h, w) float32 uniform noise in -1..1 with grains of ``cell_px`` pixels (bilinear between them)."""
    h, w = shape
    grid = rng.random((max(1, -(-h // cell_px)), max(1, -(-w // cell_px))), dtype=np.float32) * 2.0 - 1.0
    return grid if cell_px == 1 else cv2.resize(grid, (w, h), interpolation=cv2.INTER_LINEAR)


def gloss(shading: np.ndarray, inside: np.ndarray, quantile: float, strength: float) -> np.ndarray:
    """(h, w) float32 specular-like white to add on the brightest shading: 0 below the shading's ``quantile``
    over the robot pixels ``inside``, rising as a square to ``strength`` at its maximum. The shading is
    smoothed first (1.5 px), so highlights are patches, not the render's noisy pixels."""
    shading = cv2.GaussianBlur(shading, (0, 0), 1.5)
    values = shading[inside]
    lo, hi = float(np.quantile(values, quantile)), float(values.max())
    return strength * np.square(np.clip((shading - lo) / max(hi - lo, 1e-3), 0.0, 1.0))


def recolour_robot(image: np.ndarray, mask: np.ndarray, rng: np.random.Generator,
                   config: AppearanceConfig = AppearanceConfig()) -> np.ndarray:
    """``image`` with the robot's pixels (``mask`` True) in a random material: colour x the render's shading,
    maybe two-tone and textured, with gloss on the top 3..20 % of the untextured shading. Every other pixel is
    as it was; ``image`` itself comes back when the draw keeps the render's colours or the mask is empty."""
    c = config
    if not _chance(rng, c.material_probability):
        return image
    vs, us = np.nonzero(mask)
    if len(us) < 2:
        return image
    box = (slice(int(vs.min()), int(vs.max()) + 1), slice(int(us.min()), int(us.max()) + 1))
    inside = mask[box]
    rgb = image[box].astype(np.float32) * np.float32(1.0 / 255.0)
    shading = normalised_shading(rgb, inside)
    first, metallic = draw_tone(rng, c.random_colour_probability)
    gamma = rng.uniform(*c.shading_gamma_range) * (1.5 if metallic else 1.0)
    if gamma != 1.0:
        shading = np.power(shading, np.float32(gamma))
    untextured = shading
    if _chance(rng, c.texture_probability):
        amplitude = rng.uniform(0.0, c.texture_amplitude_max)
        shading = shading * (1.0 + amplitude * smooth_noise(rng, shading.shape, int(rng.integers(1, 6))))
    if _chance(rng, c.two_tone_probability):
        second, _ = draw_tone(rng, c.random_colour_probability)
        quantile, softness = rng.uniform(0.2, 0.8), rng.uniform(0.05, 0.4)
        weight = colour_axis_split(rgb, inside, quantile, softness) if rng.random() < 0.5 else None
        if weight is None:
            weight = field_split(rng, shading.shape, inside, quantile, softness)
        albedo = first + weight[..., None] * (second - first)
    else:
        albedo = np.broadcast_to(first, rgb.shape)
    out = albedo * shading[..., None]
    if metallic or _chance(rng, c.gloss_probability):
        lo, hi = c.gloss_range
        strength = rng.uniform((lo + hi) / 2, hi) if metallic else rng.uniform(lo, hi)
        out = out + gloss(untextured, inside, rng.uniform(0.8, 0.97), strength)[..., None]
    recoloured = np.clip(np.rint(out * 255.0), 0, 255).astype(np.uint8)
    result = image.copy()
    result[box][inside] = recoloured[inside]
    return result


# ---------------------------------------------------------------- lighting

def _coarse_grid(size: tuple[int, int]) -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """Quarter-resolution pixel centres of an image of ``size`` = (width, height) as (X, Y) in units of the
    half-diagonal from the image centre (a corner is at radius 1), and the coarse size (w4, h4)."""
    w, h = size
    w4, h4 = max(2, -(-w // 4)), max(2, -(-h // 4))
    half_diagonal = np.hypot(w, h) / 2
    x = ((np.arange(w4, dtype=np.float32) + 0.5) * (w / w4) - w / 2) / half_diagonal
    y = ((np.arange(h4, dtype=np.float32) + 0.5) * (h / h4) - h / 2) / half_diagonal
    X, Y = np.meshgrid(x, y)
    return X, Y, (w4, h4)


def light_blob(rng: np.random.Generator, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(h4, w4) profile 0..1 of a light: an ellipse anywhere near the image, soft (Gaussian) or hard (an
    office lamp or window: a smoothstep edge)."""
    cx, cy = rng.uniform(-1.0, 1.0), rng.uniform(-0.8, 0.8)
    rx = rng.uniform(0.1, 0.6)
    ry = rx * rng.uniform(0.3, 1.0)
    a = rng.uniform(0.0, np.pi)
    du, dv = X - cx, Y - cy
    d = np.hypot((du * np.cos(a) + dv * np.sin(a)) / rx, (-du * np.sin(a) + dv * np.cos(a)) / ry)
    if rng.random() < 0.5:
        return np.exp(-2.0 * d * d)
    edge = rng.uniform(0.05, 0.3)
    return _smoothstep((1.0 - d) / edge + 0.5)


def shadow(rng: np.random.Generator, X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """(h4, w4) profile 0..1 of a cast shadow: a band across the image or a half-plane edge, with a penumbra."""
    a = rng.uniform(0.0, 2 * np.pi)
    dist = X * np.cos(a) + Y * np.sin(a) - rng.uniform(-0.6, 0.6)
    penumbra = rng.uniform(0.01, 0.12)
    if rng.random() < 0.5:
        return _smoothstep((rng.uniform(0.05, 0.3) - np.abs(dist)) / penumbra + 0.5)
    return _smoothstep(dist / penumbra + 0.5)


def white_balance(rng: np.random.Generator, log_max: float) -> np.ndarray:
    """(3,) RGB gains of a colour cast: red against blue by exp(+-``log_max``), green against magenta by a
    third of it, scaled to keep the luminance of grey."""
    t, m = rng.uniform(-log_max, log_max), rng.uniform(-log_max / 3, log_max / 3)
    gains = np.exp(np.array([t, m, -t], np.float32))
    return gains / float(gains @ LUMA)


def illumination_gain(rng: np.random.Generator, size: tuple[int, int],
                      config: AppearanceConfig = AppearanceConfig()) -> np.ndarray | None:
    """(h4, w4, 3) float32 per-pixel RGB gain at a quarter of ``size`` = (width, height), or None when nothing
    was drawn: gradient, light blob, shadow and vignetting (their product scaled to mean 1, as auto exposure
    would), then white balance and chroma blotches."""
    c = config
    X, Y, (w4, h4) = _coarse_grid(size)
    gain = np.ones((h4, w4, 1), np.float32)
    drawn = False
    if _chance(rng, c.gradient_probability):
        a = rng.uniform(0.0, 2 * np.pi)
        gain *= (1.0 + rng.uniform(*c.gradient_range) * (X * np.cos(a) + Y * np.sin(a)))[..., None]
        drawn = True
    if _chance(rng, c.light_blob_probability):
        tint = np.exp(rng.normal(0.0, 0.1, 3)).astype(np.float32)
        gain = gain * (1.0 + rng.uniform(*c.light_blob_gain_range) * light_blob(rng, X, Y)[..., None] * tint)
        drawn = True
    if _chance(rng, c.shadow_probability):
        gain = gain * (1.0 - rng.uniform(*c.shadow_range) * shadow(rng, X, Y))[..., None]
        drawn = True
    if _chance(rng, c.vignette_probability):
        ox, oy = rng.uniform(-0.1, 0.1, 2)
        gain = gain * (1.0 - rng.uniform(*c.vignette_range) * ((X - ox) ** 2 + (Y - oy) ** 2).clip(0, 1))[..., None]
        drawn = True
    if drawn:                                # auto exposure: the light's pattern, not its total, changes
        gain = gain / float(gain.mean())
    if _chance(rng, c.white_balance_probability):
        gain = gain * white_balance(rng, c.white_balance_max)
        drawn = True
    if _chance(rng, c.chroma_noise_probability):
        coarse = rng.normal(0.0, rng.uniform(0.0, c.chroma_noise_max), (max(2, h4 // 4), max(2, w4 // 4), 3))
        coarse = (coarse - coarse.mean(axis=2, keepdims=True)).astype(np.float32)
        gain = gain * (1.0 + cv2.resize(coarse, (w4, h4), interpolation=cv2.INTER_CUBIC))
        drawn = True
    if not drawn:
        return None
    return np.ascontiguousarray(np.broadcast_to(gain, (h4, w4, 3)), dtype=np.float32)


def metered_gain(image: np.ndarray, gain: np.ndarray, target: float) -> float:
    """The scalar that brings the mean luminance of ``image`` (RGB uint8) times ``gain`` (coarse, (h4, w4, 3))
    to ``target`` (a fraction of full scale), clipped to 0.5..3 (unclipped highlights assumed)."""
    small = cv2.resize(image, (gain.shape[1], gain.shape[0]), interpolation=cv2.INTER_AREA).astype(np.float32)
    mean = float(((small * gain) @ LUMA).mean()) / 255.0
    return float(np.clip(target / max(mean, 1e-3), 0.5, 3.0))


def relight(image: np.ndarray, rng: np.random.Generator, config: AppearanceConfig = AppearanceConfig()
            ) -> np.ndarray:
    """RGB uint8 ``image`` times a smooth random illumination gain (``illumination_gain``, maybe metered to a
    target exposure, resized bilinearly), clipped; ``image`` itself when nothing was drawn."""
    h, w = image.shape[:2]
    gain = illumination_gain(rng, (w, h), config)
    if _chance(rng, config.exposure_probability):
        if gain is None:
            _, _, (w4, h4) = _coarse_grid((w, h))
            gain = np.ones((h4, w4, 3), np.float32)
        gain = gain * np.float32(metered_gain(image, gain, rng.uniform(*config.exposure_target_range)))
    if gain is None:
        return image
    full = cv2.resize(gain, (w, h), interpolation=cv2.INTER_LINEAR)
    return np.clip(np.rint(image.astype(np.float32) * full), 0, 255).astype(np.uint8)


# ---------------------------------------------------------------- photo backgrounds

def skimage_data_dir() -> Path:
    """scikit-image's bundled data folder, found without importing scikit-image."""
    spec = importlib.util.find_spec("skimage")
    if spec is None or not spec.submodule_search_locations:
        raise ModuleNotFoundError("photo backgrounds need scikit-image==0.26.0 (its wheel ships the photos): "
                                  "pip install scikit-image==0.26.0")
    return Path(list(spec.submodule_search_locations)[0]) / "data"


@functools.lru_cache(maxsize=4)
def photo_backgrounds(max_side_px: int = 640) -> tuple[np.ndarray, ...]:
    """The ``PHOTO_LICENCES`` photographs as read-only RGB uint8 arrays (grey ones as three equal channels),
    shrunk to at most ``max_side_px`` on their longer side. Read from the installed wheel once per process;
    never downloads. FileNotFoundError names a photo the installed scikit-image lacks."""
    from PIL import Image

    folder = skimage_data_dir()
    out = []
    for name in PHOTO_LICENCES:
        path = folder / name
        if not path.is_file():
            raise FileNotFoundError(f"{path} not found: photo backgrounds need scikit-image==0.26.0's data files")
        with Image.open(path) as im:
            rgb = np.asarray(im.convert("RGB"))
        f = max_side_px / max(rgb.shape[:2])
        if f < 1.0:
            rgb = cv2.resize(rgb, (round(rgb.shape[1] * f), round(rgb.shape[0] * f)), interpolation=cv2.INTER_AREA)
        rgb = np.ascontiguousarray(rgb)
        rgb.setflags(write=False)
        out.append(rgb)
    return tuple(out)


def fit_background(background_rgb: np.ndarray, size: tuple[int, int], rng: np.random.Generator) -> np.ndarray:
    """A random crop of ``background_rgb`` with the aspect of ``size`` = (width, height), zoomed in by up to
    1.5x, maybe mirrored, resized to ``size``; grey images become RGB."""
    bg = background_rgb if background_rgb.ndim == 3 else np.repeat(background_rgb[..., None], 3, axis=2)
    h, w = bg.shape[:2]
    aspect = size[0] / size[1]
    cw, ch = (w, w / aspect) if w / h < aspect else (h * aspect, h)
    zoom = rng.uniform(1.0, 1.5)
    cw, ch = max(1, int(cw / zoom)), max(1, int(ch / zoom))
    u0, v0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    crop = bg[v0:v0 + ch, u0:u0 + cw]
    if rng.random() < 0.5:
        crop = crop[:, ::-1]
    interp = cv2.INTER_AREA if cw > size[0] else cv2.INTER_LINEAR
    return cv2.resize(np.ascontiguousarray(crop[..., :3]), tuple(size), interpolation=interp)


def photo_background(rng: np.random.Generator, size: tuple[int, int], photos: Sequence[np.ndarray],
                     blur_probability: float = 0.0) -> np.ndarray:
    """(height, width, 3) uint8 background for ``size`` = (width, height) from one of ``photos``: a random
    window (zoom 1..2, then ``fit_background``'s crop, zoom up to 1.5x and mirror), per-channel gains
    (exposure 0.6..1.3, colour cast ~5 %) and, with ``blur_probability``, a defocus blur of 0.5..2.5 px."""
    photo = photos[int(rng.integers(0, len(photos)))]
    h, w = photo.shape[:2]
    zoom = float(np.exp(rng.uniform(0.0, np.log(2.0))))
    cw, ch = max(2, int(w / zoom)), max(2, int(h / zoom))
    u0, v0 = int(rng.integers(0, w - cw + 1)), int(rng.integers(0, h - ch + 1))
    bg = fit_background(photo[v0:v0 + ch, u0:u0 + cw], size, rng)
    gains = (rng.uniform(0.6, 1.3) * np.exp(rng.normal(0.0, 0.05, 3))).astype(np.float32)
    bg = np.clip(np.rint(bg.astype(np.float32) * gains), 0, 255).astype(np.uint8)
    if _chance(rng, blur_probability):
        bg = cv2.GaussianBlur(bg, (0, 0), float(rng.uniform(0.5, 2.5)))
    return bg
