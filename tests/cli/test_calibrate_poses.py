"""`armsight calibrate` from flange poses (poses.csv, no robot model) instead of joint readings: rendered
synthetic captures with known truth, the same accuracy as the joints path, and a one-line error for every
capture a user could get wrong."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.calibration.synthetic import asymmetric_scene, sample_configs, write_capture
from armsight.labeler.calibration.targets import MarkerSpec
from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.errors import InputError
from armsight.labeler.flange_poses import read_flange_poses, write_flange_poses
from armsight.labeler.transforms import pose_error
from tests.conftest import assert_clean_failure

runner = CliRunner()
CAMERA = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, (0.05, -0.08, 0.0005, -0.0003, 0.0))
BOARD = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)


def as_pose_capture(joints_capture: Path, folder: Path, model) -> Path:
    """The capture with poses.csv (FK of its joint readings) instead of joints.csv, and no robot named."""
    shutil.copytree(joints_capture, folder)
    rows = (folder / "joints.csv").read_text().splitlines()[1:]
    poses = {int(r.split(",")[0]): model.fk(np.array([float(v) for v in r.split(",")[1:]])).T_base_flange
             for r in rows if r.strip()}
    write_flange_poses(folder / "poses.csv", poses)
    (folder / "joints.csv").unlink()
    meta = json.loads((folder / "session.json").read_text())
    meta.pop("robot")
    (folder / "session.json").write_text(json.dumps(meta))
    return folder


@pytest.fixture(scope="module")
def captures(tmp_path_factory, ur5_model) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("pose_captures")
    scene = asymmetric_scene(ur5_model, CAMERA, BOARD, distance_m=1.0)
    qs, _ = sample_configs(scene, 10, np.random.default_rng(2), max_angle_deg=50)
    joints = write_capture(root / "joints", scene, qs)
    return {"joints": joints, "poses": as_pose_capture(joints, root / "poses", ur5_model)}


def calibrate(capture: Path, out: Path, *extra):
    return runner.invoke(app, ["calibrate", str(capture), "--out", str(out), *extra])


def test_flange_poses_calibrate_as_well_as_joint_readings(captures, tmp_path):
    truth = {k: np.array(v) for k, v in json.loads((captures["poses"] / "truth.json").read_text()).items()}
    results = {}
    for kind in ("joints", "poses"):
        out = tmp_path / f"{kind}.json"
        result = calibrate(captures[kind], out, "--overlays", str(tmp_path / f"over_{kind}"))
        assert result.exit_code == 0, result.output
        results[kind] = json.loads(out.read_text())
        dt, dr = pose_error(np.array(results[kind]["T_camera_base"]), truth["T_camera_base"])
        assert dt * 1000 < 1.0 and np.degrees(dr) < 0.2, (kind, dt, dr)
    assert results["poses"]["inputs"].startswith("flange poses") and "robot" not in results["poses"]
    # the same observations: the same estimate and uncertainty, whichever readings gave the flange poses
    assert np.allclose(results["poses"]["T_camera_base"], results["joints"]["T_camera_base"], atol=1e-6)
    assert np.allclose(results["poses"]["std_translation_mm"], results["joints"]["std_translation_mm"], rtol=1e-3)
    assert len(list((tmp_path / "over_poses").glob("*.png"))) == 10


def test_a_pose_noise_is_estimated_per_frame_and_keeps_the_accuracy(captures, tmp_path):
    out = tmp_path / "noisy.json"
    result = calibrate(captures["poses"], out, "--pose-noise-deg", "0.05", "--pose-noise-mm", "0.5")
    assert result.exit_code == 0, result.output
    data = json.loads(out.read_text())
    errors = data["flange_pose_errors"]
    assert len(errors) == data["frames_used"]
    assert all(len(e["rotation_deg"]) == 3 and len(e["translation_mm"]) == 3 for e in errors.values())
    truth = np.array(json.loads((captures["poses"] / "truth.json").read_text())["T_camera_base"])
    assert pose_error(np.array(data["T_camera_base"]), truth)[0] * 1000 < 1.5
    # exact poses were given: the estimated pose errors stay small against the sigmas
    assert max(abs(v) for e in errors.values() for v in e["translation_mm"]) < 0.5


def test_every_pose_capture_a_user_could_get_wrong_fails_in_one_line(captures, tmp_path, ur5_model):
    def broken(name: str, edit) -> Path:
        folder = tmp_path / name
        shutil.copytree(captures["poses"], folder)
        edit(folder)
        return folder

    def scale_quaternions(folder: Path) -> None:      # e.g. a w-first log read as x, y, z, w with a scale
        lines = (folder / "poses.csv").read_text().splitlines()
        cells = lines[2].split(",")
        cells[4:] = [f"{2 * float(c):.9f}" for c in cells[4:]]
        (folder / "poses.csv").write_text("\n".join([lines[0], lines[1], ",".join(cells), *lines[3:]]) + "\n")

    def renumber(folder: Path) -> None:
        poses = read_flange_poses(folder / "poses.csv")
        write_flange_poses(folder / "poses.csv", {k + 100: T for k, T in poses.items()})

    def w_first(folder: Path) -> None:                   # a unit quaternion in the wrong order: a wrong rotation
        poses = read_flange_poses(folder / "poses.csv")
        rows = ["frame,x,y,z,qx,qy,qz,qw"]
        for k, T in poses.items():
            x, y, z, w = Rotation.from_matrix(T[:3, :3]).as_quat()
            rows.append(f"{k},{T[0, 3]},{T[1, 3]},{T[2, 3]},{w},{x},{y},{z}")
        (folder / "poses.csv").write_text("\n".join(rows) + "\n")

    def blank_images(folder: Path) -> None:              # the board is never in view
        import cv2
        for image in (folder / "rgb").glob("*.png"):
            cv2.imwrite(str(image), np.full((CAMERA.height, CAMERA.width, 3), 128, np.uint8))

    cases = [
        (broken("no_poses", lambda f: (f / "poses.csv").unlink()), ("poses.csv", "not found"), ("--inputs", "poses")),
        (broken("no_board", blank_images), ("usable frames",), ()),
        (broken("header", lambda f: (f / "poses.csv").write_text("frame,x,y,z,qw,qx,qy,qz\n0,0,0,0,1,0,0,0\n")),
         ("header must be",), ()),
        (broken("norm", scale_quaternions), ("norm", "unit quaternion"), ()),
        (broken("mismatch", renumber), ("do not match",), ()),
        (broken("order", w_first), ("x, y, z, w",), ()),
    ]
    for folder, words, extra in cases:
        out = tmp_path / f"{folder.name}.json"
        assert_clean_failure(calibrate(folder, out, *extra), out, *words)
    with pytest.raises(InputError, match="both sigmas"):
        from armsight.labeler.calibration.calibrate import CalibrateConfig
        CalibrateConfig(pose_noise_deg=0.1)


def test_auto_takes_the_joint_readings_where_both_are_there(captures, tmp_path, ur5_model):
    both = tmp_path / "both"
    shutil.copytree(captures["joints"], both)
    shutil.copy2(captures["poses"] / "poses.csv", both / "poses.csv")
    out = tmp_path / "both.json"
    assert calibrate(both, out).exit_code == 0
    assert json.loads(out.read_text())["inputs"].startswith("joint readings")
    out2 = tmp_path / "both_poses.json"
    assert calibrate(both, out2, "--inputs", "poses").exit_code == 0
    assert json.loads(out2.read_text())["inputs"].startswith("flange poses")
