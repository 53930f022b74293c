"""Occlusion from measured depth, joint visibility, and the labeller against a simulation's truth."""

from __future__ import annotations

import json

import cv2
import numpy as np

from labeler.camera import CameraIntrinsics, project_points
from labeler.dataset import read_dataset
from labeler.label import label_frame
from labeler.labelling import LabelConfig, label_sessions
from labeler.render import RobotRenderer
from labeler.transforms import invert, look_at, transform_points
from tests.conftest import truth_T_camera_base

CAM = CameraIntrinsics(512, 424, 365.0, 365.0, 256.0, 212.0)


def test_occluder_in_measured_depth_removes_exactly_its_pixels(ur5_model):
    T_camera_base = invert(look_at([1.4, 0.9, 0.9], [0.0, 0.0, 0.35]))
    q = np.array([0.2, -1.0, 1.2, -0.6, 1.4, 0.0])
    fk = ur5_model.fk(q)
    rr = RobotRenderer(ur5_model, CAM)
    depth_r, mask_r = rr.render(T_camera_base, fk.T_base_geometries)
    rr.close()
    joints_px = project_points(CAM, transform_points(T_camera_base, fk.joints_base_m))
    # the measured depth sees the robot (plus noise) on a wall 3 m away, and a hand 25 cm in front of joint 2
    rng = np.random.default_rng(0)
    measured = np.where(mask_r, depth_r + rng.normal(0, 0.003, depth_r.shape), 3.0).astype(np.float32)
    u, v = np.round(joints_px[2]).astype(int)
    occluder = np.zeros_like(mask_r)
    occluder[v - 12:v + 12, u - 12:u + 12] = True
    measured[occluder] = depth_r[v, u] - 0.25
    # a few pixels with no reading inside the robot keep the rendered mask
    measured[mask_r & ~occluder] = np.where(rng.random((mask_r & ~occluder).sum()) < 0.05, 0,
                                            measured[mask_r & ~occluder])
    lab = label_frame(CAM, T_camera_base, fk.joints_base_m, depth_r, mask_r, measured)
    assert np.array_equal(lab.mask, mask_r & ~occluder)
    assert lab.occluded_pixels == (mask_r & occluder).sum() > 0
    assert lab.joint_visibility[2] == "occluded"
    others = [vis for i, vis in enumerate(lab.joint_visibility) if i != 2
              and np.abs(joints_px[i] - joints_px[2]).max() > 16]
    assert others and all(vis == "visible" for vis in others)
    # no depth at all: the rendered mask stands and every in-frame joint is visible
    lab0 = label_frame(CAM, T_camera_base, fk.joints_base_m, depth_r, mask_r, np.zeros_like(measured))
    assert np.array_equal(lab0.mask, mask_r) and set(lab0.joint_visibility) == {"visible"}


def test_joint_out_of_frame_and_behind_camera(ur5_model):
    fk = ur5_model.fk(np.zeros(6))
    # camera looking at the base from close by: the far wrist leaves the image
    T_camera_base = invert(look_at([0.0, -0.6, 0.1], [0.0, 0.0, 0.09]))
    depth = np.zeros((CAM.height, CAM.width), np.float32)
    lab = label_frame(CAM, T_camera_base, fk.joints_base_m, depth, depth > 0, None)
    assert lab.joint_visibility[0] == "visible"
    assert "out_of_frame" in lab.joint_visibility
    # camera between base and wrist, looking at the base: the wrist is behind it
    T_back = invert(look_at([0.4, 0.0, 0.09], [0.0, 0.0, 0.09], up=(0, 0, 1)))
    lab2 = label_frame(CAM, T_back, fk.joints_base_m, depth, depth > 0, None)
    behind = transform_points(T_back, fk.joints_base_m)[:, 2] <= 0
    assert behind.any()
    assert all(lab2.joint_visibility[i] == "out_of_frame" for i in np.flatnonzero(behind))
    assert all(np.isnan(lab2.joints_px[i]).all() for i in np.flatnonzero(behind))


def test_labeller_reproduces_simulation_truth(sim_ur5, tmp_path):
    """The labeller with the true calibration matches truth.json: masks IoU >= 0.99 on pixels no occluder
    covers, joints and base within 1 mm."""
    out = tmp_path / "dataset"
    stats = label_sessions([sim_ur5 / "session"], [truth_T_camera_base(sim_ur5)], out, LabelConfig(workers=1))
    truth = json.loads((sim_ur5 / "truth.json").read_text())
    ds = read_dataset(out)
    assert stats.frames == len(ds.samples) == len(truth["frames"]) == 6
    assert ds.meta["robots"]["ur5"]["joints"][0] == "shoulder_pan_joint"
    for s, t in zip(ds.samples, truth["frames"]):
        true_mask = cv2.imread(str(sim_ur5 / t["mask"]), cv2.IMREAD_UNCHANGED) > 0
        full = cv2.imread(str(sim_ur5 / t["full_mask"]), cv2.IMREAD_UNCHANGED) > 0
        not_occluded = ~(full & ~true_mask)  # pixels where nothing stands in front of the robot
        mask = ds.load_mask(s)
        if true_mask.sum() > 500:
            union = ((mask | true_mask) & not_occluded).sum()
            assert (mask & true_mask).sum() / union >= 0.99
        np.testing.assert_allclose(s.joints_camera_m, t["joints_camera_m"], atol=1e-3)
        np.testing.assert_allclose(s.base_camera_m, t["base_camera_m"], atol=1e-3)
        assert len(s.joint_visibility) == 6 and (out / s.rgb).is_file() and (out / s.depth).is_file()


def test_two_sessions_into_one_dataset_with_workers(sim_ur5, tmp_path):
    T = truth_T_camera_base(sim_ur5)
    out = tmp_path / "ds"
    stats = label_sessions([sim_ur5 / "session", sim_ur5 / "session"], [T, T], out, LabelConfig(workers=2),
                           progress=lambda d, t: None)
    ds = read_dataset(out)
    assert stats.frames == 12 and len({s.id for s in ds.samples}) == 12
    assert len(ds.meta["sessions"]) == 2
