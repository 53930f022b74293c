"""Calibration targets as textured meshes in the marker's own frame (docs/formats.md), for rendering.

Frames are OpenCV's, as its estimators return them: ArUco origin at the marker's centre, x right, y up on
the printed image, z out of the face; ChArUco origin at the board's top-left outer corner, x right, y down
on the printed image, so z points into the board (its printed face looks along -z).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import trimesh
from PIL import Image


@dataclass(frozen=True)
class MarkerGeometry:
    """A target's meshes and the points a detector finds on it, all in the marker frame (m)."""

    meshes: list                    # trimesh meshes: the printed face (textured) and a backing plate
    corners_marker: np.ndarray      # (n, 3) detectable corners: ArUco's 4 in OpenCV order, or ChArUco's
    front_normal_marker: np.ndarray  # (3,) unit normal of the printed face
    spec: dict


def _dictionary(name: str):
    if not hasattr(cv2.aruco, name):
        raise ValueError(f"unknown ArUco dictionary '{name}'")
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _textured_quad(x0: float, x1: float, y0: float, y1: float, image: np.ndarray, y_up: bool,
                   normal_sign: float, offset_z: float) -> trimesh.Trimesh:
    """Quad [x0, x1] x [y0, y1] at z = offset_z showing ``image`` (row 0 at y1 if ``y_up`` else at y0)."""
    v = np.array([[x0, y0, offset_z], [x1, y0, offset_z], [x1, y1, offset_z], [x0, y1, offset_z]])
    faces = np.array([[0, 1, 2], [0, 2, 3]]) if normal_sign > 0 else np.array([[0, 2, 1], [0, 3, 2]])
    tex_v = np.array([0.0, 0.0, 1.0, 1.0]) if y_up else np.array([1.0, 1.0, 0.0, 0.0])
    uv = np.column_stack([[0.0, 1.0, 1.0, 0.0], tex_v])
    quad = trimesh.Trimesh(v, faces, process=False)
    rgb = np.repeat(image[..., None], 3, axis=2) if image.ndim == 2 else image
    quad.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(rgb))
    return quad


def _backing(x0: float, x1: float, y0: float, y1: float, behind_z: float) -> trimesh.Trimesh:
    slab = trimesh.creation.box(extents=[x1 - x0, y1 - y0, 0.003])
    slab.apply_translation([(x0 + x1) / 2, (y0 + y1) / 2, behind_z])
    slab.visual.face_colors = np.array([90, 90, 95, 255], np.uint8)
    return slab


def marker_geometry(spec: dict, px_per_m: float = 4000.0) -> MarkerGeometry:
    """Meshes and corners of the target ``spec`` (a session.json ``marker`` object)."""
    kind = spec.get("kind")
    dictionary = _dictionary(spec["dictionary"])
    if kind == "aruco":
        side = float(spec["side_m"])
        px = int(round(side * px_per_m / 8)) * 8
        border = side * 0.25
        img = cv2.aruco.generateImageMarker(dictionary, int(spec["id"]), px)
        b_px = int(round(px * 0.25))
        img = cv2.copyMakeBorder(img, b_px, b_px, b_px, b_px, cv2.BORDER_CONSTANT, value=255)
        h = side / 2 + border
        face = _textured_quad(-h, h, -h, h, img, y_up=True, normal_sign=1.0, offset_z=0.0)
        back = _backing(-h, h, -h, h, -0.0016)
        s = side / 2
        corners = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]], float)
        return MarkerGeometry([face, back], corners, np.array([0.0, 0.0, 1.0]), dict(spec))
    if kind == "charuco":
        nx, ny, sq = int(spec["squares_x"]), int(spec["squares_y"]), float(spec["square_m"])
        board = cv2.aruco.CharucoBoard((nx, ny), sq, float(spec["marker_m"]), dictionary)
        px_sq = int(round(sq * px_per_m / 4)) * 4
        img = board.generateImage((nx * px_sq, ny * px_sq), marginSize=0, borderBits=1)
        m = sq * 0.5
        m_px = px_sq // 2
        img = cv2.copyMakeBorder(img, m_px, m_px, m_px, m_px, cv2.BORDER_CONSTANT, value=255)
        x0, x1, y0, y1 = -m, nx * sq + m, -m, ny * sq + m
        face = _textured_quad(x0, x1, y0, y1, img, y_up=False, normal_sign=-1.0, offset_z=0.0)
        back = _backing(x0, x1, y0, y1, 0.0016)
        corners = np.asarray(board.getChessboardCorners(), float).reshape(-1, 3)
        return MarkerGeometry([face, back], corners, np.array([0.0, 0.0, -1.0]), dict(spec))
    raise ValueError(f"marker kind must be 'aruco' or 'charuco', got '{kind}'")
