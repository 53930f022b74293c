"""The simulator against its own truth: geometry, calibration captures, determinism, the Kinect model."""

from __future__ import annotations

import filecmp
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from armsight.labeler.camera import CameraIntrinsics, preset
from armsight.labeler.collision import SelfCollision
from armsight.labeler.kinematics import RobotModel
from armsight.labeler.robots import robot_spec
from armsight.labeler.session import load_session
from armsight.labeler.simulate.kinect import KinectModel, axial_noise_std_m, kinect_depth
from armsight.labeler.transforms import invert, make_transform, pose_error


def _truth(sim: Path) -> dict:
    return json.loads((sim / "truth.json").read_text())


def test_truth_matches_session_and_kinematics(sim_ur5, ur5_model):
    truth = _truth(sim_ur5)
    T_camera_base = np.array(truth["T_camera_base"])
    distance = np.linalg.norm(invert(T_camera_base)[:3, 3])
    assert 1.0 - 1e-6 <= distance <= 3.0 + 1e-6
    session = load_session(sim_ur5 / "session")
    assert [f.index for f in session.frames] == [f["frame"] for f in truth["frames"]]
    checker = SelfCollision(ur5_model)
    for f, sf in zip(truth["frames"], session.frames):
        q = np.array(f["q"])
        np.testing.assert_allclose(sf.q, q, atol=1e-8)
        assert not checker.collides(q) and ur5_model.within_limits(q).all()
        fk = ur5_model.fk(q)
        np.testing.assert_allclose(f["T_camera_flange"], T_camera_base @ fk.T_base_flange, atol=1e-9)
        visible = cv2.imread(str(sim_ur5 / f["mask"]), cv2.IMREAD_UNCHANGED) > 0
        full = cv2.imread(str(sim_ur5 / f["full_mask"]), cv2.IMREAD_UNCHANGED) > 0
        assert not (visible & ~full).any()  # what is seen of the robot is part of its silhouette
        assert 0.02 < f["coverage"] < 0.35
        depth = cv2.imread(str(sim_ur5 / "session" / "depth" / f"{f['frame']:06d}.png"), cv2.IMREAD_UNCHANGED)
        assert depth.dtype == np.uint16 and (depth == 0).any() and (depth > 0).mean() > 0.3
    # people walk through this recording: some frame has robot pixels hidden
    assert truth["scene"]["people"] >= 1 and truth["scene"]["second_robot"]
    capture = json.loads((sim_ur5 / "calibration_capture" / "session.json").read_text())
    assert capture["marker"]["kind"] == "aruco" and capture["marker"]["side_m"] >= 0.1
    assert len(truth["calibration_capture"]) == 16
    T_flange_marker = np.array(truth["T_flange_marker"])
    for c in truth["calibration_capture"]:
        T = T_camera_base @ ur5_model.fk(np.array(c["q"])).T_base_flange @ T_flange_marker
        np.testing.assert_allclose(c["T_camera_marker"], T, atol=1e-9)


def _aruco_detector():
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_5X5_100), params)


def test_aruco_capture_detected_and_pnp_agrees_with_truth(sim_ur5):
    """OpenCV finds the marker in most frames; PnP on its corners agrees with the true marker pose within
    what corner noise allows for the marker's size in pixels."""
    truth = _truth(sim_ur5)
    camera = CameraIntrinsics.from_json(truth["camera"])
    s = truth["marker"]["side_m"] / 2
    obj = np.array([[-s, s, 0], [s, s, 0], [s, -s, 0], [-s, -s, 0]])
    detector = _aruco_detector()
    facing = [c for c in truth["calibration_capture"] if c["pose_kind"] == "facing"]
    assert len(facing) >= 12
    detected = 0
    sigma_px = 0.5  # corner accuracy the check allows (sub-pixel detector on a blurred, noisy image)
    for c in truth["calibration_capture"]:
        img = cv2.imread(str(sim_ur5 / "calibration_capture" / "rgb" / f"{c['frame']:06d}.png"), cv2.IMREAD_GRAYSCALE)
        corners, ids, _ = detector.detectMarkers(img)
        found = len(ids) > 0 and 7 in np.asarray(ids).ravel() if ids is not None else False
        if c["pose_kind"] != "facing":
            continue
        if not found:
            continue
        detected += 1
        px = corners[list(np.asarray(ids).ravel()).index(7)].reshape(4, 2)
        assert np.median(np.linalg.norm(px - np.array(c["corners_px"]), axis=1)) < 1.0
        ok, rvec, tvec = cv2.solvePnP(obj, px, camera.K, camera.dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        assert ok
        T_pnp = make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel())
        T_true = np.array(c["T_camera_marker"])
        side_px = np.mean(np.linalg.norm(np.roll(px, 1, axis=0) - px, axis=1))
        z = T_true[2, 3]
        # a corner error e moves the scale-derived depth by about z * e / side_px; allow 4 sigma
        t_err, r_err_deg = pose_error(T_pnp, T_true)
        assert t_err <= z * 4 * sigma_px / side_px * np.sqrt(2) + 0.002, (c["frame"], t_err, side_px)
        assert r_err_deg <= np.degrees(12 * sigma_px / side_px) + 0.5, (c["frame"], r_err_deg, side_px)
    assert detected >= 0.8 * len(facing)


def test_charuco_capture_detected_and_matches_truth(tmp_path):
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    sim = simulate_session(SimulateConfig("ur5", frames=1, seed=7, marker="charuco", capture_frames=10,
                                          occluder_probability=0.0, second_robot_probability=0.0), tmp_path / "c")
    truth = _truth(sim)
    m = truth["marker"]
    camera = CameraIntrinsics.from_json(truth["camera"])
    board = cv2.aruco.CharucoBoard((m["squares_x"], m["squares_y"]), m["square_m"], m["marker_m"],
                                   cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, m["dictionary"])))
    detector = cv2.aruco.CharucoDetector(board)
    facing = [c for c in truth["calibration_capture"] if c["pose_kind"] == "facing"]
    good = 0
    for c in facing:
        img = cv2.imread(str(sim / "calibration_capture" / "rgb" / f"{c['frame']:06d}.png"), cv2.IMREAD_GRAYSCALE)
        ch_corners, ch_ids, _, _ = detector.detectBoard(img)
        if ch_ids is None or len(ch_ids) < 8:
            continue
        obj, img_pts = board.matchImagePoints(ch_corners, ch_ids)
        spread = np.linalg.svd(obj.reshape(-1, 3)[:, :2] - obj.reshape(-1, 3)[:, :2].mean(0), compute_uv=False)
        if spread[1] < m["square_m"]:  # corners along one line: PnP is ill-posed
            continue
        good += 1
        ids = np.asarray(ch_ids).ravel()
        err = np.linalg.norm(ch_corners.reshape(-1, 2) - np.array(c["corners_px"])[ids], axis=1)
        assert np.median(err) < 0.6
        ok, rvec, tvec = cv2.solvePnP(obj, img_pts, camera.K, camera.dist)
        t_err, _ = pose_error(make_transform(cv2.Rodrigues(rvec)[0], tvec.ravel()), np.array(c["T_camera_marker"]))
        square_px = camera.fx * m["square_m"] / c["marker_distance_m"]
        assert t_err <= c["marker_distance_m"] * 4 * 0.5 / (square_px * np.sqrt(len(ids))) * 4 + 0.003
    assert good >= 0.7 * len(facing)


def _tree(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*") if p.is_file())


def test_same_seed_same_files_whatever_the_workers_and_different_seeds_differ(tmp_path):
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate

    base = dict(robot="ur3", frames=3, capture_frames=3, recordings=2, occluder_probability=1.0)
    simulate(SimulateConfig(seed=11, workers=1, **base), tmp_path / "a")
    simulate(SimulateConfig(seed=11, workers=2, **base), tmp_path / "b")
    simulate(SimulateConfig(seed=12, workers=1, **{**base, "recordings": 1}), tmp_path / "c")
    a, b = tmp_path / "a", tmp_path / "b"
    files = _tree(a)
    assert files == _tree(b) and "recordings.json" in files
    assert "recording_001/calibration_capture/rgb/000002.png" in files
    assert [f for f in files if not filecmp.cmp(a / f, b / f, shallow=False)] == []
    t0, t1, tc = _truth(a / "recording_000"), _truth(a / "recording_001"), _truth(tmp_path / "c")
    assert pose_error(np.array(t0["T_camera_base"]), np.array(t1["T_camera_base"]))[0] > 0.05
    assert pose_error(np.array(t0["T_camera_base"]), np.array(tc["T_camera_base"]))[0] > 0.05
    assert not filecmp.cmp(a / "recording_000/session/rgb/000000.png", tmp_path / "c/session/rgb/000000.png",
                           shallow=False)


def _wall_depth(camera: CameraIntrinsics, z_m: float) -> np.ndarray:
    """Rendered depth of a fronto-parallel wall at ``z_m``, through the project's renderer."""
    import trimesh

    from armsight.labeler.render import Renderer

    wall = trimesh.creation.box(extents=[20.0, 20.0, 0.01])
    with Renderer(camera) as r:
        r.add_object("wall", [[wall]])
        r.set_poses("wall", [make_transform(np.eye(3), [0, 0, z_m + 0.005])])
        depth, _ = r.render_depth()
    return depth


@pytest.mark.parametrize("z_m", [1.0, 3.0])
def test_depth_noise_on_a_flat_wall_matches_the_model(z_m):
    camera = preset("kinect_v2")
    model = KinectModel()
    depth = _wall_depth(camera, z_m)
    np.testing.assert_allclose(depth[depth > 0], z_m, atol=1e-4)
    assert (depth > 0).all()
    measured = kinect_depth(depth, np.ones_like(depth), camera, model, np.random.default_rng(0)) / 1000.0
    centre = measured[100:-100, 100:-100]
    assert (centre > 0).all()
    err = centre - z_m
    sigma = float(axial_noise_std_m(model, z_m))
    expected = np.sqrt(sigma ** 2 + model.quantum_m ** 2 / 12)  # Gaussian noise, then 1 mm rounding
    assert abs(err.std() / expected - 1) < 0.05, (err.std(), expected)
    assert abs(err.mean()) < 0.1e-3
    assert np.allclose(np.round(centre * 1000), centre * 1000)  # whole millimetres
    beyond = kinect_depth(np.full_like(depth, 5.0), np.ones_like(depth), camera, model, np.random.default_rng(0))
    assert not beyond.any()  # past the 4.5 m range: no reading


def test_depth_has_no_reading_at_edges_grazing_or_dark_surfaces():
    camera = CameraIntrinsics(200, 160, 150.0, 150.0, 99.5, 79.5)
    model = KinectModel()
    rng = np.random.default_rng(1)
    depth = np.full((160, 200), 2.0, np.float32)
    depth[40:120, 50:150] = 1.2  # a box in front of a wall
    out = kinect_depth(depth, np.ones_like(depth), camera, model, rng)
    assert not out[40:120, 49:51].any() and not out[39:41, 50:150].any()  # the box's outline (flying pixels)
    assert out[60:100, 70:130].all() and out[:30].all()
    # a floor seen at a grazing angle: rows far from the camera lose their readings
    v = np.arange(160, dtype=np.float32)[:, None] - 79.5
    floor = np.where(v > 1, 0.3 * 150.0 / np.maximum(v, 1e-3), 0).astype(np.float32) * np.ones((1, 200))
    floor[floor > 4.4] = 0
    out = kinect_depth(floor, np.ones_like(floor), camera, model, rng)
    assert out[150:].mean() > 0 and (out[83:88] == 0).mean() > 0.9
    dark = kinect_depth(np.full((160, 200), 1.5, np.float32), np.full((160, 200), 0.05, np.float32), camera, model,
                        rng)
    assert 0.6 < (dark == 0).mean() < 0.8  # dark_dropout_probability = 0.7


def test_self_collision_check(ur5_model):
    checker = SelfCollision(ur5_model)
    assert not checker.collides(np.zeros(6))
    folded = np.array([0.0, -1.57, 3.1, 0.0, 0.0, 0.0])  # forearm folded back onto the upper arm
    assert checker.collides(folded) and checker.colliding_pairs(folded)
    iiwa = RobotModel(robot_spec("iiwa"))
    assert not SelfCollision(iiwa).collides(np.zeros(7))


def test_an_off_centre_camera_keeps_the_distance_of_the_centred_one(ur5_model):
    # the distance is set by the coverage the robot would have centred; turning the camera away afterwards
    # must not move it (measured off centre, the part out of frame reads as too small a robot)
    from armsight.labeler.simulate.recorder import SimulateConfig, _Probe, place_camera

    camera = preset("kinect_v2").scaled(0.25)
    probe = _Probe(ur5_model, camera, None, None)
    q = np.zeros((6, 6))
    q[:, 1] = -np.linspace(0.3, 1.2, 6)
    for seed in range(1, 6):
        poses = {}
        for p in (0.0, 1.0):
            config = SimulateConfig(off_centre_probability=p, camera=camera, distance_m=(0.3, 5.0),
                                    coverage=(0.2, 0.3))
            poses[p] = place_camera(np.random.default_rng(seed), ur5_model, camera, q, config, probe)
        (T_centred, centred), (T_off, off) = poses[0.0], poses[1.0]
        assert off["off_centre"] and not centred["off_centre"]
        assert off["distance_m"] == pytest.approx(centred["distance_m"], abs=1e-9), seed
        np.testing.assert_allclose(T_off[:3, 3], T_centred[:3, 3], atol=1e-9)
        turn = np.degrees(np.arccos(np.clip(T_off[:3, 2] @ T_centred[:3, 2], -1, 1)))
        assert 15 < turn < 40                      # turned by the off-centre yaw, 0.22-0.32 of width / fx
