"""Label overlays for a person to check: mask tinted, joints and base drawn, visibility shown."""

from __future__ import annotations

import cv2
import numpy as np

from .frame_labels import OCCLUDED, OUT_OF_FRAME, UNKNOWN, VISIBLE

_VIS_COLOR = {VISIBLE: (0, 255, 0), OCCLUDED: (255, 160, 0), UNKNOWN: (0, 160, 255), OUT_OF_FRAME: (255, 0, 0)}


def draw_label_overlay(rgb: np.ndarray, mask: np.ndarray, joints_px: np.ndarray, visibility: list[str],
                       base_px: np.ndarray | None = None, tint=(255, 0, 255), alpha: float = 0.45) -> np.ndarray:
    """RGB image with the mask tinted, the kinematic chain as lines and joints as discs coloured by visibility
    (green visible, orange occluded, blue unknown: labelled without depth; out-of-frame joints are not drawn).
    Base is a white square."""
    out = rgb.copy()
    tint_img = np.zeros_like(out)
    tint_img[:] = tint
    blend = cv2.addWeighted(out, 1 - alpha, tint_img, alpha, 0)
    out[mask] = blend[mask]
    contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_SIMPLE)
    cv2.drawContours(out, contours, -1, tint, 1, cv2.LINE_AA)
    pts = [base_px] if base_px is not None else []
    pts += list(joints_px)
    finite = [p is not None and np.all(np.isfinite(p)) for p in pts]
    for a, b, fa, fb in zip(pts[:-1], pts[1:], finite[:-1], finite[1:]):
        if fa and fb:
            cv2.line(out, _pt(a), _pt(b), (255, 255, 255), 1, cv2.LINE_AA)
    for i, (p, vis) in enumerate(zip(joints_px, visibility)):
        if vis == OUT_OF_FRAME or not np.all(np.isfinite(p)):
            continue
        cv2.circle(out, _pt(p), 4, _VIS_COLOR[vis], -1, cv2.LINE_AA)
        cv2.circle(out, _pt(p), 4, (0, 0, 0), 1, cv2.LINE_AA)
        cv2.putText(out, str(i), (_pt(p)[0] + 5, _pt(p)[1] - 5), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255),
                    1, cv2.LINE_AA)
    if base_px is not None and np.all(np.isfinite(base_px)):
        x, y = _pt(base_px)
        cv2.rectangle(out, (x - 4, y - 4), (x + 4, y + 4), (255, 255, 255), -1)
    return out


def _pt(p) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))
