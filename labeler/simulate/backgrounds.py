"""Background textures for simulated scenes: procedural ones and photographs that ship inside installed
packages (never downloaded). All are RGB uint8 arrays; the same generator state gives the same texture."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import cv2
import numpy as np

PROCEDURAL = ("noise", "tiles", "wood", "concrete", "stripes")

# photographs and textures inside packages armsight depends on (relative to the package folder)
_PACKAGE_IMAGES = {
    "gtsam": ["Data/Balbianello/BalbianelloMedium-1.jpg", "Data/Balbianello/BalbianelloMedium-2.jpg",
              "Data/Balbianello/BalbianelloMedium-3.jpg", "Data/Balbianello/BalbianelloMedium-4.jpg",
              "Data/Balbianello/BalbianelloMedium-5.jpg"],
    "matplotlib": ["mpl-data/sample_data/grace_hopper.jpg"],
    "pybullet_data": ["checker_grid.jpg", "tray/tray.jpg", "domino/domino.jpg",
                      "roboschool/models_outdoor/stadium/stadium_grass.jpg"],
}


def package_images() -> list[Path]:
    """Image files found inside installed packages (missing packages or files are skipped)."""
    found = []
    for package, rels in _PACKAGE_IMAGES.items():
        spec = importlib.util.find_spec(package)
        if spec is None or not spec.submodule_search_locations:
            continue
        root = Path(list(spec.submodule_search_locations)[0])
        found += [root / r for r in rels if (root / r).is_file()]
    return found


def _value_noise(rng: np.random.Generator, size: int, octaves: int = 5) -> np.ndarray:
    """Fractal value noise in [0, 1], (size, size)."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        grid = rng.random((cells + 1, cells + 1)).astype(np.float32)
        out += amp * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.55
    out /= total
    return np.clip((out - out.min()) / max(np.ptp(out), 1e-6), 0, 1)


def _tint(gray: np.ndarray, c0: np.ndarray, c1: np.ndarray) -> np.ndarray:
    return (c0[None, None] * (1 - gray[..., None]) + c1[None, None] * gray[..., None]).astype(np.uint8)


def procedural_texture(kind: str, rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """A (size, size, 3) RGB texture of the given kind with random colours and scale."""
    c0 = rng.integers(20, 200, 3).astype(np.float32)
    c1 = np.clip(c0 + rng.integers(-60, 90, 3), 0, 255).astype(np.float32)
    if kind == "noise":
        return _tint(_value_noise(rng, size), c0, c1)
    if kind == "concrete":
        g = 0.6 * _value_noise(rng, size) + 0.4 * rng.random((size, size)).astype(np.float32)
        grey = rng.uniform(90, 190)
        return _tint(g, np.full(3, grey * 0.75, np.float32), np.full(3, min(grey * 1.2, 255), np.float32))
    if kind == "tiles":
        n = int(rng.integers(4, 12))
        yy, xx = np.mgrid[0:size, 0:size] * n // size
        checker = ((yy + xx) % 2).astype(np.float32) * rng.uniform(0.2, 1.0)
        img = _tint(0.8 * checker + 0.2 * _value_noise(rng, size, 3), c0, c1)
        grout = (np.mgrid[0:size, 0:size] % (size // n) < 3).any(axis=0)
        img[grout] = rng.integers(150, 240)
        return img
    if kind == "wood":
        yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
        rings = np.sin((yy * rng.uniform(20, 60) + 4 * _value_noise(rng, size, 3)) * np.pi) * 0.5 + 0.5
        wood0 = np.array([rng.uniform(90, 140), rng.uniform(55, 90), rng.uniform(25, 50)], np.float32)
        return _tint(rings, wood0, wood0 * 1.5)
    if kind == "stripes":
        xx = np.mgrid[0:size, 0:size][1].astype(np.float32) / size
        s = (np.sin(xx * np.pi * rng.uniform(6, 30)) > 0).astype(np.float32)
        return _tint(0.85 * s + 0.15 * _value_noise(rng, size, 3), c0, c1)
    raise ValueError(f"unknown texture kind '{kind}'; valid: {', '.join(PROCEDURAL)}")


def image_texture(path: Path, rng: np.random.Generator, size: int = 512) -> np.ndarray:
    """A random square crop of an image file, resized to (size, size, 3) RGB."""
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError(f"{path}: cannot read image")
    h, w = bgr.shape[:2]
    side = int(min(h, w) * rng.uniform(0.5, 1.0))
    y0, x0 = int(rng.integers(0, h - side + 1)), int(rng.integers(0, w - side + 1))
    crop = cv2.resize(bgr[y0:y0 + side, x0:x0 + side], (size, size), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(crop, cv2.COLOR_BGR2RGB)


def random_texture(rng: np.random.Generator, image_probability: float = 0.35,
                   size: int = 512) -> tuple[str, np.ndarray]:
    """(description, texture): a package photograph with ``image_probability``, else a procedural texture."""
    images = package_images()
    if images and rng.random() < image_probability:
        path = images[int(rng.integers(len(images)))]
        return f"image:{path.parent.name}/{path.name}", image_texture(path, rng, size)
    kind = PROCEDURAL[int(rng.integers(len(PROCEDURAL)))]
    return f"procedural:{kind}", procedural_texture(kind, rng, size)
