"""A simulated eye-in-hand recording (the camera on the flange, the calibration target fixed): its truth agrees
with the kinematics, `label` gives each frame the mask and labels of the truth from that frame's joints and the
calibration's T_flange_camera, and `calibrate` on its capture finds the camera's pose on the flange."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.transforms import invert, pose_error

runner = CliRunner()


@pytest.fixture(scope="module")
def sim_hand(tmp_path_factory) -> Path:
    """4 frames and a 10-pose capture from a 320x265 hand camera (the Kinect v2 model scaled down)."""
    from armsight.labeler.camera import preset
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    out = tmp_path_factory.mktemp("sim_hand") / "ur5"
    simulate_session(SimulateConfig("ur5", frames=4, seed=1, capture_frames=10, mount="eye_in_hand", workers=0,
                                    occluder_probability=0.0, camera=preset("kinect_v2").scaled(0.625)), out)
    return out


def _truth(sim: Path) -> dict:
    return json.loads((sim / "truth.json").read_text())


def test_hand_recording_truth_follows_the_flange(sim_hand, ur5_model):
    truth = _truth(sim_hand)
    T_fc, T_bt = np.array(truth["T_flange_camera"]), np.array(truth["T_base_target"])
    assert truth["scene"]["mount"] == "eye_in_hand" and "T_camera_base" not in truth
    for f in truth["frames"]:
        T_cb = np.array(f["T_camera_base"])
        np.testing.assert_allclose(T_cb, invert(ur5_model.fk(np.array(f["q"])).T_base_flange @ T_fc), atol=1e-9)
        np.testing.assert_allclose(f["base_camera_m"], T_cb[:3, 3], atol=1e-9)
    assert len({tuple(np.round(f["base_camera_m"], 6)) for f in truth["frames"]}) == 4     # the camera moves
    for c in truth["calibration_capture"]:
        T = invert(ur5_model.fk(np.array(c["q"])).T_base_flange @ T_fc) @ T_bt
        np.testing.assert_allclose(c["T_camera_marker"], T, atol=1e-9)
    meta = json.loads((sim_hand / "calibration_capture" / "session.json").read_text())
    assert meta["mount"] == "eye_in_hand"
    true = json.loads((sim_hand / "calibration_true.json").read_text())
    assert true["mount"] == "eye_in_hand" and np.allclose(true["T_flange_camera"], T_fc)


def test_label_moves_the_camera_with_the_flange(sim_hand, tmp_path):
    out = tmp_path / "dataset"
    result = runner.invoke(app, ["label", str(sim_hand / "session"), "-c", str(sim_hand / "calibration_true.json"),
                                 "--out", str(out), "--workers", "1"])
    assert result.exit_code == 0, result.output
    truth = {f["frame"]: f for f in _truth(sim_hand)["frames"]}
    samples = [json.loads(line) for line in (out / "samples.jsonl").read_text().splitlines()]
    assert len(samples) == 4
    seen = 0
    for s in samples:
        t = truth[s["frame"]]
        np.testing.assert_allclose(s["joints_camera_m"], t["joints_camera_m"], atol=1e-6)
        np.testing.assert_allclose(s["base_camera_m"], t["base_camera_m"], atol=1e-6)
        mask = cv2.imread(str(out / s["mask"]), cv2.IMREAD_UNCHANGED) > 0
        visible = cv2.imread(str(sim_hand / t["mask"]), cv2.IMREAD_UNCHANGED) > 0
        if visible.sum() >= 50:
            seen += 1
            assert (mask & visible).sum() / (mask | visible).sum() > 0.97, s["frame"]
        else:
            assert mask.sum() < 50 + visible.sum()
    assert seen >= 2                           # the arm is in the hand camera's view in some frames
    meta = json.loads((out / "dataset.json").read_text())
    session = next(iter(meta["sessions"].values()))
    assert session["mount"] == "eye_in_hand" and "T_camera_base" not in session


def test_calibrate_the_hand_capture(sim_hand, tmp_path):
    out = tmp_path / "calibration.json"
    result = runner.invoke(app, ["calibrate", str(sim_hand / "calibration_capture"), "--out", str(out)])
    assert result.exit_code == 0, result.output
    data, truth = json.loads(out.read_text()), _truth(sim_hand)
    assert data["mount"] == "eye_in_hand" and data["frames_used"] >= 8
    dt, dr = pose_error(np.array(data["T_flange_camera"]), np.array(truth["T_flange_camera"]))
    assert dt * 1000 < 3.0 and np.degrees(dr) < 0.2, (dt, dr)      # rendered, detected corners at 320x265
    dt, dr = pose_error(np.array(data["T_base_target"]), np.array(truth["T_base_target"]))
    assert dt * 1000 < 3.0 and np.degrees(dr) < 0.5, (dt, dr)


def test_simulate_command_writes_a_hand_recording(tmp_path):
    out = tmp_path / "sim"
    result = runner.invoke(app, ["simulate", "--out", str(out), "--frames", "2", "--no-capture", "--workers", "1",
                                 "--mount", "eye-in-hand", "--occluder-probability", "0"])
    assert result.exit_code == 0, result.output
    truth = _truth(out)
    assert truth["scene"]["mount"] == "eye_in_hand" and len(truth["frames"]) == 2
    from armsight.labeler.calibration.result import CameraOnFlange, load_calibration

    placement = load_calibration(out / "calibration_true.json").camera_placement()
    assert isinstance(placement, CameraOnFlange)
    assert np.allclose(placement.T_flange_camera, truth["T_flange_camera"])
