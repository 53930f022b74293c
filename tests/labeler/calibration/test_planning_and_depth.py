"""plan-poses (information-driven pose choice, limits, view, self-collision) and the depth ICP check."""

from __future__ import annotations

import json

import numpy as np

from armsight.labeler.calibration.depth_check import check_calibration
from armsight.labeler.calibration.planning import PlanConfig, plan_poses, select_poses
from armsight.labeler.calibration.quality import Targets, normalized_camera_covariance
from armsight.labeler.calibration.refine import information_matrix
from armsight.labeler.calibration.synthetic import marker_view_ok, sample_configs
from armsight.labeler.collision import SelfCollision
from armsight.labeler.transforms import make_transform, matrix_from_rotvec, pose_error


def test_selected_poses_beat_random_ones(aruco_scene):
    _, Ts = sample_configs(aruco_scene, 150, np.random.default_rng(0))
    targets = Targets()
    chosen, info = select_poses(aruco_scene, Ts, 8, 0.5, targets)
    points = aruco_scene.spec.object_points()

    def worst(idx):
        i = information_matrix(aruco_scene.T_camera_base, aruco_scene.T_flange_marker, [Ts[k] for k in idx],
                               [points] * len(idx), aruco_scene.camera, 0.5)
        return np.trace(normalized_camera_covariance(i, aruco_scene.T_camera_base, targets))

    rng = np.random.default_rng(1)
    random_scores = [worst(rng.choice(len(Ts), 8, replace=False)) for _ in range(10)]
    assert len(set(chosen)) == 8 and worst(chosen) < min(random_scores)


def test_plan_poses_writes_valid_configurations(tmp_path, ur5_model):
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"width": 512, "height": 424, "fx": 365.0, "fy": 365.0, "cx": 256.0, "cy": 212.0}))
    out = tmp_path / "poses.csv"
    res = plan_poses(PlanConfig("ur5", cam, count=6, candidates=200, seed=2), out)
    lines = out.read_text().splitlines()
    assert lines[0] == "frame,q0,q1,q2,q3,q4,q5" and len(lines) == 7
    qs = np.array([[float(v) for v in line.split(",")[1:]] for line in lines[1:]])
    assert np.allclose(qs, res.qs, atol=1e-6)
    assert np.all(ur5_model.within_limits(qs))
    from armsight.labeler.calibration.planning import default_T_camera_base, default_T_flange_marker
    from armsight.labeler.calibration.synthetic import Scene
    from armsight.labeler.calibration.targets import shipped_spec
    from armsight.labeler.camera import load_camera

    scene = Scene(ur5_model, load_camera(cam), shipped_spec("aruco"), default_T_camera_base(),
                  default_T_flange_marker(shipped_spec("aruco")))
    check = SelfCollision(ur5_model)
    for q in qs:
        assert marker_view_ok(scene, ur5_model.fk(q).T_base_flange, 55.1) and not check.collides(q)
    assert len(res.std_translation_mm) == 3 and res.verdict in ("good", "needs more poses")


def test_depth_check_recovers_a_bumped_camera(sim_ur5):
    T_true = np.array(json.loads((sim_ur5 / "truth.json").read_text())["T_camera_base"])
    bump = make_transform(matrix_from_rotvec(np.radians([0.3, -0.4, 0.2])), [0.008, -0.005, 0.006])
    res = check_calibration(sim_ur5 / "session", bump @ T_true, frames=4)
    dt, dr = pose_error(res.T_camera_base_refined, T_true)
    assert dt < 0.002 and np.degrees(dr) < 0.15, (dt, dr)
    assert res.offset_mm > 8 and res.rms_after_mm < res.rms_before_mm
