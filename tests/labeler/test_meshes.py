"""The corpus renderer's decimated robot meshes against the URDFs' full visual meshes."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.meshes import geometry_meshes, simplified_parts, welded
from armsight.labeler.robots import registry_names
from armsight.labeler.simulate.corpus import _Models
from armsight.labeler.transforms import invert, look_at

from .test_render import raycast

CAMERA = CameraIntrinsics(320, 240, 300.0, 300.0, 159.5, 119.5)


def silhouette(parts_camera: list[trimesh.Trimesh]) -> np.ndarray:
    """The pixels whose ray (through CAMERA) hits one of the meshes (camera frame)."""
    return raycast(CAMERA, parts_camera)[1]


@pytest.fixture(scope="module")
def models():
    return _Models()


@pytest.mark.parametrize("name", registry_names())
def test_decimated_meshes_keep_the_full_meshes_surface_and_silhouette(models, name):
    model = models.model(name)
    full = geometry_meshes(model.visual, model.spec.mesh_colors)
    simple = [simplified_parts(p) for p in full]
    area_full = sum(m.area for parts in full for m in parts)
    area_simple = sum(m.area for parts in simple for m in parts)
    faces_full, faces_simple = (sum(len(m.faces) for parts in ms for m in parts) for ms in (full, simple))
    assert faces_simple < 0.3 * faces_full
    # a decimated triangle soup loses whole triangles: the Panda's meshes kept 65 % of their area before the weld
    assert area_simple / area_full > 0.97

    q = np.clip(np.full(model.dof, 0.4), model.lower_limits, model.upper_limits)
    fk = model.fk(q, "visual")
    points = np.vstack([(T[:3, :3] @ m.vertices.T).T + T[:3, 3] for parts, T in zip(full, fk.T_base_geometries)
                        for m in parts])
    centre, extent = points.mean(axis=0), np.ptp(points, axis=0).max()
    T_camera_base = invert(look_at(centre + extent * np.array([1.1, 0.9, 0.5]), centre))
    masks = []
    for meshes in (full, simple):
        placed = [m.copy().apply_transform(T_camera_base @ T) for parts, T in zip(meshes, fk.T_base_geometries)
                  for m in parts]
        masks.append(silhouette(placed))
    assert masks[0].sum() > 2000
    iou = (masks[0] & masks[1]).sum() / (masks[0] | masks[1]).sum()
    assert iou > 0.97, f"{name}: decimated silhouette IoU {iou:.3f} with the full meshes'"


def test_welding_a_triangle_soup_joins_its_faces():
    box = trimesh.creation.box()
    soup = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(3 * len(box.faces)).reshape(-1, 3),
                           process=False)
    assert len(soup.vertices) == 36
    w = welded(soup)
    assert len(w.vertices) == 8 and len(w.faces) == 12 and w.is_watertight
