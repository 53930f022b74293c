"""The renderer against independent geometry: open3d ray casting through every pixel's ray, and a box."""

from __future__ import annotations

import cv2
import numpy as np
import open3d as o3d
import pytest
import trimesh

from armsight.labeler.camera import CameraIntrinsics, preset, undistorted_rays
from armsight.labeler.meshes import geometry_meshes
from armsight.labeler.render import Renderer, RobotRenderer
from armsight.labeler.transforms import invert, look_at, make_transform

PINHOLE = CameraIntrinsics(512, 424, 365.0, 365.0, 256.0, 212.0)


def raycast(camera: CameraIntrinsics, parts_camera: list[trimesh.Trimesh]) -> tuple[np.ndarray, np.ndarray]:
    """Depth (z, m) and mask from open3d, casting each pixel centre's (undistorted) ray."""
    scene = o3d.t.geometry.RaycastingScene()
    for p in parts_camera:
        scene.add_triangles(np.asarray(p.vertices, np.float32), np.asarray(p.faces, np.uint32))
    rays = undistorted_rays(camera)
    d = np.concatenate([rays, np.ones(rays.shape[:2] + (1,))], -1)
    r = np.concatenate([np.zeros_like(d), d], -1).reshape(-1, 6).astype(np.float32)
    t = scene.cast_rays(o3d.core.Tensor(r))["t_hit"].numpy().reshape(camera.height, camera.width)
    hit = np.isfinite(t)
    return np.where(hit, t, 0.0), hit  # direction has z = 1, so t is the z depth


def robot_in_camera(model, T_camera_base, q, mesh_set):
    fk = model.fk(q, mesh_set)
    parts = []
    for meshes, T in zip(geometry_meshes(model.geometry_model(mesh_set)), T_camera_base @ fk.T_base_geometries):
        for m in meshes:
            parts.append(m.copy().apply_transform(T))
    return fk, parts


@pytest.mark.parametrize("camera,mesh_set", [(PINHOLE, "visual"), (PINHOLE, "collision"),
                                             (preset("kinect_v2"), "visual")],
                         ids=["pinhole-visual", "pinhole-collision", "kinect-distortion-visual"])
def test_robot_render_matches_raycast(ur5_model, camera, mesh_set):
    T_camera_base = invert(look_at([1.1, 0.9, 0.8], [0.0, 0.0, 0.35]))
    q = np.array([0.3, -1.2, 1.4, -0.5, 1.2, 0.2])
    fk, parts = robot_in_camera(ur5_model, T_camera_base, q, mesh_set)
    rr = RobotRenderer(ur5_model, camera, mesh_set)
    depth, mask = rr.render(T_camera_base, fk.T_base_geometries)
    rr.close()
    depth_ref, mask_ref = raycast(camera, parts)
    assert mask_ref.sum() > 3000
    iou = (mask & mask_ref).sum() / (mask | mask_ref).sum()
    assert iou >= 0.99
    both = mask & mask_ref
    err = np.abs(depth[both] - depth_ref[both])
    if not camera.has_distortion:
        assert err.max() < 1e-3
    else:
        # distorted images are resampled (nearest) from a 2x pinhole render: exact away from depth edges
        interior = cv2.erode(both.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        err_in = np.abs(depth[interior] - depth_ref[interior])
        assert np.median(err) < 1e-3 and np.mean(err_in < 1e-3) > 0.9


def test_robot_partly_out_of_frame_and_behind_camera(ur5_model):
    """The cropped depth pass falls back to the whole image when the robot reaches behind the camera, also
    right after a cropped pass (one renderer for the whole sequence, as the labeller uses it)."""
    cam = preset("kinect_v2")
    q = np.array([0.0, -0.3, 0.2, -0.5, 1.2, 0.2])
    rr = RobotRenderer(ur5_model, cam, "collision")
    far = invert(look_at([2.0, 0.6, 0.8], [0.0, 0.0, 0.3]))
    for eye, target in [([0.5, 0.35, 0.35], [0.0, 0.0, 0.3]), ([0.35, 0.0, 0.12], [-0.5, 0.0, 0.1])]:
        rr.render(far, robot_in_camera(ur5_model, far, q, "collision")[0].T_base_geometries)  # a cropped pass
        T_camera_base = invert(look_at(eye, target))
        fk, parts = robot_in_camera(ur5_model, T_camera_base, q, "collision")
        depth, mask = rr.render(T_camera_base, fk.T_base_geometries)
        assert rr.renderer._window(rr.renderer._nodes["robot"]) is None  # the whole-image case
        _, mask_ref = raycast(cam, parts)
        assert mask_ref.sum() > 1000
        assert (mask & mask_ref).sum() / (mask | mask_ref).sum() >= 0.99
    rr.close()


def test_box_at_known_pose_gives_geometric_depth():
    """A 0.4 m cube whose front face is 1.5 m ahead: depth 1.5 m on exactly the pixels whose centres project
    inside the face (pixel centres at integer coordinates, OpenCV's convention)."""
    cam = CameraIntrinsics(160, 120, 100.0, 100.0, 79.3, 60.2)
    box = trimesh.creation.box(extents=[0.4, 0.4, 0.4])
    with Renderer(cam) as r:
        r.add_object("box", [[box]])
        r.set_poses("box", [make_transform(np.eye(3), [0.05, -0.03, 1.7])])
        depth, index = r.render_depth()
    u, v = np.meshgrid(np.arange(cam.width), np.arange(cam.height))
    x, y = (u - cam.cx) / cam.fx * 1.5, (v - cam.cy) / cam.fy * 1.5
    face = (np.abs(x - 0.05) < 0.2) & (np.abs(y + 0.03) < 0.2)
    assert np.array_equal(index > 0, face)
    np.testing.assert_allclose(depth[face], 1.5, atol=1e-4)
    assert np.all(depth[~face] == 0)


def test_distorted_camera_follows_opencv_distortion():
    """With the Kinect preset's distortion, a flat square covers the pixels whose undistorted rays
    (cv2.undistortPoints) hit it; differences only on its boundary, and far fewer than its perimeter."""
    cam = preset("kinect_v2")
    square = trimesh.creation.box(extents=[0.3, 0.3, 1e-4])
    with Renderer(cam) as r:
        r.add_object("square", [[square]])
        r.set_poses("square", [make_transform(np.eye(3), [0.6, 0.45, 1.2])])
        _, index = r.render_depth()
    rays = undistorted_rays(cam) * 1.2
    expected = (np.abs(rays[..., 0] - 0.6) < 0.15) & (np.abs(rays[..., 1] - 0.45) < 0.15)
    diff = (index > 0) != expected
    edge = cv2.dilate(expected.astype(np.uint8), np.ones((3, 3))) != cv2.erode(expected.astype(np.uint8),
                                                                                 np.ones((3, 3)))
    perimeter = edge.sum() / 2
    assert expected.sum() > 5000
    assert np.all(edge[diff]) and diff.sum() < 0.15 * perimeter


@pytest.mark.parametrize("name", ["ur5", "ur10", "panda"])
def test_labelling_meshes_decimated_to_half_keep_the_silhouette(name):
    """``label --mesh-fraction 0.5`` against the full meshes, through the Kinect's distorted camera:
    mask IoU >= 0.999 over the frames (each >= 0.997) and depth within 1 mm (p99) where both see the robot."""
    from armsight.labeler.kinematics import RobotModel
    from armsight.labeler.robots import robot_spec

    model = RobotModel(robot_spec(name))
    camera = preset("kinect_v2")
    T_camera_base = invert(look_at([1.6, 1.0, 0.9], [0.0, 0.0, 0.45]))
    rng = np.random.default_rng(3)
    lo, hi = np.maximum(model.lower_limits, -2.5), np.minimum(model.upper_limits, 2.5)
    fks = [model.fk(rng.uniform(lo, hi)) for _ in range(6)]
    renders = {}
    for fraction in (1.0, 0.5):   # one EGL context at a time
        rr = RobotRenderer(model, camera, keep_fraction=fraction)
        renders[fraction] = [rr.render(T_camera_base, fk.T_base_geometries) for fk in fks]
        rr.close()
    inter = union = 0
    for (d_full, m_full), (d_half, m_half) in zip(*renders.values()):
        assert m_full.sum() > 2000
        assert (m_full & m_half).sum() / (m_full | m_half).sum() >= 0.997   # a far, small robot's few edge pixels
        inter, union = inter + (m_full & m_half).sum(), union + (m_full | m_half).sum()
        both = m_full & m_half
        assert np.percentile(np.abs(d_full[both] - d_half[both]), 99) < 1e-3
    assert inter / union >= 0.999
