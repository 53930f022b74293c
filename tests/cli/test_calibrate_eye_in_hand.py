"""`armsight calibrate --mount eye-in-hand` (the camera on the flange, the target fixed) on rendered synthetic
captures with known truth, from joint readings and from flange poses; plan-poses for the hand camera; and a
one-line error where a capture or calibration is of the other mount."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.calibration.synthetic import asymmetric_hand_scene, sample_configs, write_capture
from armsight.labeler.calibration.targets import MarkerSpec
from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.transforms import pose_error
from tests.cli.test_calibrate_poses import as_pose_capture
from tests.conftest import assert_choice_refused, assert_clean_failure

runner = CliRunner()
CAMERA = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, (0.05, -0.08, 0.0005, -0.0003, 0.0))
BOARD = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)


@pytest.fixture(scope="module")
def captures(tmp_path_factory, ur5_model) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("hand_captures")
    scene = asymmetric_hand_scene(ur5_model, CAMERA, BOARD)
    qs, _ = sample_configs(scene, 10, np.random.default_rng(4), max_angle_deg=50)
    joints = write_capture(root / "joints", scene, qs)
    return {"joints": joints, "poses": as_pose_capture(joints, root / "poses", ur5_model)}


def calibrate(capture: Path, out: Path, *extra):
    return runner.invoke(app, ["calibrate", str(capture), "--out", str(out), *extra])


def truth(capture: Path) -> dict:
    data = json.loads((capture / "truth.json").read_text())
    return {k: np.array(data[k]) for k in ("T_flange_camera", "T_base_target")}


def test_hand_camera_calibrates_from_joints_and_from_poses(captures, tmp_path):
    t = truth(captures["joints"])
    results = {}
    for kind, extra in (("joints", ("--mount", "eye-in-hand")), ("poses", ())):   # poses: the mount from session.json
        out = tmp_path / f"{kind}.json"
        result = calibrate(captures[kind], out, "--overlays", str(tmp_path / f"over_{kind}"), *extra)
        assert result.exit_code == 0, result.output
        assert "eye-in-hand" in result.output and "T_flange_camera" in result.output
        data = results[kind] = json.loads(out.read_text())
        assert data["mount"] == "eye_in_hand" and "T_camera_base" not in data and "T_flange_marker" not in data
        assert data["calibrate_config"]["mount"] == "eye_in_hand"
        for name, tol_mm in (("T_flange_camera", 1.0), ("T_base_target", 1.0)):
            dt, dr = pose_error(np.array(data[name]), t[name])
            assert dt * 1000 < tol_mm and np.degrees(dr) < 0.2, (kind, name, dt, dr)
        assert len(data["std_base_target_translation_mm"]) == 3 and "flange axes" in data["std_frames"]
        assert len(list((tmp_path / f"over_{kind}").glob("*.png"))) == 10
    assert results["poses"]["inputs"].startswith("flange poses")
    assert np.allclose(results["poses"]["T_flange_camera"], results["joints"]["T_flange_camera"], atol=1e-6)
    assert np.allclose(results["poses"]["std_translation_mm"], results["joints"]["std_translation_mm"], rtol=1e-3)
    # the calibration reads back as a camera on the flange: each frame's T_camera_base from its flange pose
    from armsight.labeler.calibration.result import CameraOnFlange, load_calibration

    placement = load_calibration(tmp_path / "joints.json").camera_placement()
    assert isinstance(placement, CameraOnFlange)
    T_bf = np.array([[0.0, -1, 0, 0.3], [1, 0, 0, 0.1], [0, 0, 1, 0.5], [0, 0, 0, 1]])
    assert np.allclose(placement.T_camera_base(T_bf) @ T_bf @ placement.T_flange_camera, np.eye(4), atol=1e-12)


def test_a_capture_of_the_other_mount_fails_in_one_line(captures, tmp_path):
    out = tmp_path / "c.json"
    assert_clean_failure(calibrate(captures["joints"], out, "--mount", "eye-to-hand"), out, "session.json",
                         "eye-in-hand", "eye-to-hand")
    unmarked = tmp_path / "unmarked"                  # no 'mount' stated: solved as eye-to-hand, it does not fit
    shutil.copytree(captures["joints"], unmarked)
    meta = json.loads((unmarked / "session.json").read_text())
    meta.pop("mount")
    (unmarked / "session.json").write_text(json.dumps(meta))
    assert_clean_failure(calibrate(unmarked, out), out, "does not fit")
    assert calibrate(unmarked, out, "--mount", "eye-in-hand").exit_code == 0
    out.unlink()
    meta["mount"] = "eye-on-base"
    (unmarked / "session.json").write_text(json.dumps(meta))
    assert_clean_failure(calibrate(unmarked, out), out, "session.json", "'mount' must be one of")
    assert_choice_refused(calibrate(unmarked, out, "--mount", "hand"), out, "hand", "eye-to-hand", "eye-in-hand")


def test_plan_poses_for_the_hand_camera(tmp_path, captures, ur5_model):
    from armsight.labeler.calibration.planning import PlanConfig, default_T_base_target, default_T_flange_camera
    from armsight.labeler.calibration.planning import plan_poses as plan
    from armsight.labeler.calibration.synthetic import EyeInHandScene, marker_view_ok
    from armsight.labeler.calibration.targets import shipped_spec
    from armsight.labeler.collision import SelfCollision

    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps(CAMERA.to_json()))
    out = tmp_path / "plan.csv"
    res = plan(PlanConfig("ur5", cam, count=6, candidates=120, seed=3, mount="eye_in_hand"), out)
    qs = np.array([[float(v) for v in line.split(",")[1:]] for line in out.read_text().splitlines()[1:]])
    assert qs.shape == (6, 6) and np.allclose(qs, res.qs, atol=1e-6)
    spec = shipped_spec("aruco")
    scene = EyeInHandScene(ur5_model, CAMERA, spec, default_T_flange_camera(), default_T_base_target(spec))
    check = SelfCollision(ur5_model)
    for q in qs:
        assert marker_view_ok(scene, ur5_model.fk(q).T_base_flange, 55.1) and not check.collides(q)
    assert len(res.std_translation_mm) == 3 and res.verdict in ("good", "needs more poses")
    # a rough eye-in-hand calibration sets the mount; its target pose is where the plan looks
    calib = tmp_path / "rough.json"
    assert calibrate(captures["joints"], calib).exit_code == 0
    result = runner.invoke(app, ["plan-poses", "--camera", str(cam), "--calibration", str(calib), "--marker",
                                 str(captures["joints"] / "session.json"), "--count", "5", "--candidates", "80",
                                 "--out", str(tmp_path / "plan2.csv")])
    assert result.exit_code == 0, result.output
    assert "T_flange_camera" in result.output
    out3 = tmp_path / "plan3.csv"
    assert_clean_failure(runner.invoke(app, ["plan-poses", "--camera", str(cam), "--calibration", str(calib),
                                             "--mount", "eye-to-hand", "--out", str(out3)]), out3,
                         "eye-in-hand", "eye-to-hand")


def test_calibrate_check_refuses_a_hand_camera(captures, tmp_path):
    calib = tmp_path / "hand.json"
    assert calibrate(captures["poses"], calib).exit_code == 0
    out = tmp_path / "checked.json"
    result = runner.invoke(app, ["calibrate-check", str(captures["joints"]), "-c", str(calib), "--refine",
                                 "--out", str(out)])
    assert_clean_failure(result, out, "needs a fixed camera", "hand.json")
