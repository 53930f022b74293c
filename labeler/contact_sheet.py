"""A contact sheet: a grid of a dataset's frames (each letterboxed to one tile size), with the labelled
mask outlined and the joints dotted (red visible, yellow occluded, blue unknown: labelled without depth), so
a person can judge a corpus at a glance."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .dataset import read_dataset
from .frame_labels import OCCLUDED, UNKNOWN, VISIBLE

JOINT_COLOURS = {VISIBLE: (255, 0, 0), OCCLUDED: (255, 200, 0), UNKNOWN: (0, 120, 255)}   # RGB


def contact_sheet(dataset: str | Path, count: int = 64, seed: int = 0, tile_px: tuple[int, int] = (240, 180),
                  columns: int = 8, labels: bool = True) -> np.ndarray:
    """(H, W, 3) RGB grid of ``count`` random frames of ``dataset`` (seeded), each scaled into a tile."""
    ds = read_dataset(dataset)
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(ds.samples), size=min(count, len(ds.samples)), replace=False)
    tw, th = tile_px
    rows = -(-len(picks) // columns)
    sheet = np.full((rows * th, columns * tw, 3), 255, np.uint8)
    for k, i in enumerate(picks):
        s = ds.samples[int(i)]
        img = ds.load_rgb(s)
        if labels:
            mask = ds.load_mask(s).astype(np.uint8)
            contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
            cv2.drawContours(img, contours, -1, (0, 255, 0), max(1, img.shape[1] // 320))
            for uv, vis in zip(s.joints_px, s.joint_visibility):
                if uv is None or vis not in JOINT_COLOURS:   # out of frame
                    continue
                colour = JOINT_COLOURS[vis]
                cv2.circle(img, (int(round(uv[0])), int(round(uv[1]))), max(2, img.shape[1] // 160), colour, -1)
        h, w = img.shape[:2]
        f = min(tw / w, th / h)
        small = cv2.resize(img, (max(1, int(w * f)), max(1, int(h * f))), interpolation=cv2.INTER_AREA)
        r, c = divmod(k, columns)
        y0 = r * th + (th - small.shape[0]) // 2
        x0 = c * tw + (tw - small.shape[1]) // 2
        sheet[y0:y0 + small.shape[0], x0:x0 + small.shape[1]] = small
    return sheet
