"""`armsight calibrate` (and make-target) through the CLI on rendered synthetic captures with known truth;
every bad input gives one line on stderr, exit 2 and no calibration.json."""

from __future__ import annotations

import json
import re
import shutil
import zlib
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.calibration.synthetic import asymmetric_scene, sample_configs, write_capture
from armsight.labeler.calibration.targets import MarkerSpec, shipped_spec
from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.transforms import pose_error
from tests.conftest import assert_choice_refused, assert_clean_failure

runner = CliRunner()
CAMERA = CameraIntrinsics(640, 480, 600.0, 600.0, 319.5, 239.5, (0.05, -0.08, 0.0005, -0.0003, 0.0))
BOARD = MarkerSpec("charuco", "DICT_5X5_100", squares_x=5, squares_y=7, square_m=0.04, marker_m=0.03)


def _capture(root: Path, ur5_model, spec, frames: int, seed: int) -> Path:
    scene = asymmetric_scene(ur5_model, CAMERA, spec, distance_m=1.0)
    qs, _ = sample_configs(scene, frames, np.random.default_rng(seed), max_angle_deg=50)
    return write_capture(root / spec.kind, scene, qs)


@pytest.fixture(scope="module")
def captures(tmp_path_factory, ur5_model) -> dict[str, Path]:
    root = tmp_path_factory.mktemp("captures")
    return {"aruco": _capture(root, ur5_model, shipped_spec("aruco"), 12, 1),
            "charuco": _capture(root, ur5_model, BOARD, 10, 2)}


@pytest.fixture()
def aruco_copy(captures, tmp_path) -> Path:
    dst = tmp_path / "capture"
    shutil.copytree(captures["aruco"], dst)
    return dst


def run_calibrate(capture: Path, out: Path, *extra):
    return runner.invoke(app, ["calibrate", str(capture), "--out", str(out), *extra])


def truth(capture: Path) -> dict:
    return {k: np.array(v) for k, v in json.loads((capture / "truth.json").read_text()).items()}


@pytest.mark.parametrize("kind, tol_mm", [("aruco", 3.0), ("charuco", 1.0)])
def test_calibrate_rendered_capture_matches_truth(captures, tmp_path, kind, tol_mm):
    capture = captures[kind]
    out = tmp_path / "calibration.json"
    result = run_calibrate(capture, out, "--overlays", str(tmp_path / "over"))
    assert result.exit_code == 0, result.output
    assert "verdict" in result.output and "frames used" in result.output
    data = json.loads(out.read_text())
    for key in ("T_camera_base", "T_flange_marker", "reprojection_rms_px", "frames_used", "frames_rejected",
                "std_translation_mm", "std_rotation_deg", "verdict"):
        assert key in data
    assert data["verdict"] in ("good", "needs more poses", "degenerate")
    t = truth(capture)
    dt, dr = pose_error(np.array(data["T_camera_base"]), t["T_camera_base"])
    assert dt * 1000 < tol_mm and np.degrees(dr) < 0.2, (dt, dr)
    assert len(list((tmp_path / "over").glob("*.png"))) == len(list((capture / "rgb").glob("*.png")))
    # the label command reads the result
    from armsight.labeler.calibration.result import load_calibration

    assert np.allclose(load_calibration(out).T_camera_base, data["T_camera_base"])


def test_renamed_frame_order_gives_the_same_result(aruco_copy, captures, tmp_path):
    rgb = sorted((aruco_copy / "rgb").glob("*.png"))
    lines = (aruco_copy / "joints.csv").read_text().splitlines()
    n = len(rgb)
    perm = np.random.default_rng(3).permutation(n)
    for p in rgb:
        p.rename(p.with_name("old_" + p.name))
    rows = [lines[0]]
    for new, old in enumerate(perm):
        (aruco_copy / "rgb" / f"old_{old:06d}.png").rename(aruco_copy / "rgb" / f"{new:06d}.png")
        rows.append(f"{new}," + lines[1 + old].split(",", 1)[1])
    (aruco_copy / "joints.csv").write_text("\n".join(rows) + "\n")
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert run_calibrate(captures["aruco"], a).exit_code == 0
    assert run_calibrate(aruco_copy, b).exit_code == 0
    Ta, Tb = (np.array(json.loads(p.read_text())["T_camera_base"]) for p in (a, b))
    assert np.allclose(Ta, Tb, atol=1e-9)


def _edit_marker(capture: Path, **changes):
    meta = json.loads((capture / "session.json").read_text())
    meta["marker"].update(changes)
    (capture / "session.json").write_text(json.dumps(meta))


def test_fewer_than_three_usable_frames(aruco_copy, tmp_path):
    for p in sorted((aruco_copy / "rgb").glob("*.png"))[2:]:
        p.unlink()
    lines = (aruco_copy / "joints.csv").read_text().splitlines()
    (aruco_copy / "joints.csv").write_text("\n".join(lines[:3]) + "\n")
    out = tmp_path / "calibration.json"
    assert_clean_failure(run_calibrate(aruco_copy, out), out, "only 2 usable frames", "at least 3")


@pytest.mark.parametrize("change, words", [
    ({"dictionary": "DICT_4X4_50"}, ("usable frames", "marker not detected", "check session.json's marker")),
    ({"id": 9}, ("usable frames", "id 9 not found", "check session.json's marker")),
    ({"side_m": 0.07}, ("does not fit", "marker size")),
])
def test_marker_spec_that_does_not_match_the_images(aruco_copy, tmp_path, change, words):
    _edit_marker(aruco_copy, **change)
    out = tmp_path / "calibration.json"
    assert_clean_failure(run_calibrate(aruco_copy, out), out, *words)


def test_joints_csv_with_wrong_joint_count(aruco_copy, tmp_path):
    lines = (aruco_copy / "joints.csv").read_text().splitlines()
    (aruco_copy / "joints.csv").write_text("\n".join(line.rsplit(",", 1)[0] for line in lines) + "\n")
    out = tmp_path / "calibration.json"
    assert_clean_failure(run_calibrate(aruco_copy, out), out, "joints.csv", "5 joint columns", "6 joints")


def test_joints_that_do_not_match_the_images(aruco_copy, tmp_path):
    lines = (aruco_copy / "joints.csv").read_text().splitlines()
    rows = [line.split(",", 1) for line in lines[1:]]
    rolled = [f"{a},{b}" for (a, _), (_, b) in zip(rows, rows[3:] + rows[:3])]
    (aruco_copy / "joints.csv").write_text("\n".join([lines[0]] + rolled) + "\n")
    out = tmp_path / "calibration.json"
    assert_clean_failure(run_calibrate(aruco_copy, out), out, "joints.csv")


def test_refinement_that_does_not_converge(captures):
    from armsight.labeler.calibration.calibrate import CalibrateConfig, calibrate_capture
    from armsight.labeler.errors import InputError

    with pytest.raises(InputError, match="did not converge"):
        calibrate_capture(captures["aruco"], CalibrateConfig(max_iterations=1))


def test_missing_marker_and_refused_options(aruco_copy, tmp_path):
    out = tmp_path / "calibration.json"
    meta = json.loads((aruco_copy / "session.json").read_text())
    marker = meta.pop("marker")
    (aruco_copy / "session.json").write_text(json.dumps(meta))
    assert_clean_failure(run_calibrate(aruco_copy, out), out, "no 'marker'")
    meta["marker"] = marker
    (aruco_copy / "session.json").write_text(json.dumps(meta))
    # 4 corners per ArUco frame cannot pin down the intrinsics from these poses
    assert_clean_failure(run_calibrate(aruco_copy, out, "--refine-intrinsics"), out, "--refine-intrinsics")
    assert_clean_failure(run_calibrate(aruco_copy, out, "--joint-noise-deg", "9"), out, "--joint-noise-deg")


def test_make_target_writes_true_size_pdf_and_spec(tmp_path):
    out = tmp_path / "target.pdf"
    result = runner.invoke(app, ["make-target", "--marker", "aruco", "--out", str(out), "--side-m", "0.12"])
    assert result.exit_code == 0, result.output
    pdf = out.read_bytes()
    assert pdf.startswith(b"%PDF")
    box = [float(v) for v in re.search(rb"/MediaBox \[([\d. ]+)\]", pdf).group(1).split()]
    assert np.allclose(box, [0, 0, 210 / 25.4 * 72, 297 / 25.4 * 72], atol=0.01)     # A4 in points
    # the marker image is placed at exactly 120 mm square (the image matrix in the page content stream)
    sizes = []
    for m in re.finditer(rb"stream\r?\n(.*?)endstream", pdf, re.S):
        try:
            content = zlib.decompress(m.group(1))
        except zlib.error:
            continue
        for a, b, c, d in re.findall(rb"([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+([-\d.]+)\s+"
                                     rb"[-\d.]+\s+[-\d.]+\s+cm\s*/I\w+ Do",
                                     content):
            sizes.append((abs(float(a)), abs(float(d))))
    assert sizes and np.allclose(sizes[0], 120 / 25.4 * 72, atol=0.01), sizes
    spec = json.loads(out.with_suffix(".json").read_text())
    assert spec == {"kind": "aruco", "dictionary": "DICT_5X5_100", "id": 7, "side_m": 0.12}
    result = runner.invoke(app, ["make-target", "--marker", "charuco", "--out", str(tmp_path / "b.pdf"),
                                 "--paper", "a5"])
    assert_choice_refused(result, tmp_path / "b.pdf", "a5", "a4", "a3", "letter")


def test_plan_poses_cli(tmp_path):
    cam = tmp_path / "camera.json"
    cam.write_text(json.dumps({"width": 512, "height": 424, "fx": 365.0, "fy": 365.0, "cx": 256.0, "cy": 212.0}))
    out = tmp_path / "poses.csv"
    result = runner.invoke(app, ["plan-poses", "--robot", "ur5", "--camera", str(cam), "--count", "5",
                                 "--candidates", "150", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "wrote 5 poses" in result.output and len(out.read_text().splitlines()) == 6
    result = runner.invoke(app, ["plan-poses", "--camera", str(cam), "--count", "2", "--out", str(out)])
    assert result.exit_code == 2 and "--count must be >= 3" in result.output


def test_calibrate_check_cli_reports_and_refines(sim_ur5, tmp_path):
    T_true = np.array(json.loads((sim_ur5 / "truth.json").read_text())["T_camera_base"])
    bumped = T_true.copy()
    bumped[:3, 3] += [0.006, 0.004, -0.005]
    calib = tmp_path / "calibration.json"
    calib.write_text(json.dumps({"T_camera_base": bumped.tolist()}))
    out = tmp_path / "fixed.json"
    result = runner.invoke(app, ["calibrate-check", str(sim_ur5 / "session"), "-c", str(calib), "--frames", "3",
                                 "--refine"])
    assert result.exit_code == 2 and "--refine needs --out" in result.output
    result = runner.invoke(app, ["calibrate-check", str(sim_ur5 / "session"), "-c", str(calib), "--frames", "3",
                                 "--refine", "--out", str(out)])
    assert result.exit_code == 0, result.output
    assert "base origin offset" in result.output
    fixed = np.array(json.loads(out.read_text())["T_camera_base"])
    assert pose_error(fixed, T_true)[0] < 0.002


def test_simulated_capture_calibrate_then_label_matches_truth_within_reported_uncertainty(sim_ur5, tmp_path):
    """`armsight simulate` output: calibrate its calibration_capture/, label its session/ with the result;
    every joint lies within 4 reported standard deviations (covariance propagated to the point) of truth."""
    calib = tmp_path / "calibration.json"
    result = run_calibrate(sim_ur5 / "calibration_capture", calib)
    assert result.exit_code == 0, result.output
    data = json.loads(calib.read_text())
    t = json.loads((sim_ur5 / "truth.json").read_text())
    dt, _ = pose_error(np.array(data["T_camera_base"]), np.array(t["T_camera_base"]))
    assert dt < 0.005
    out = tmp_path / "dataset"
    result = runner.invoke(app, ["label", str(sim_ur5 / "session"), "-c", str(calib), "--out", str(out),
                                 "--workers", "1"])
    assert result.exit_code == 0, result.output
    X = np.array(data["T_camera_base"])
    cov = np.array(data["covariance"])[:6, :6]            # body [rot, trans] of T_camera_base
    truth_frames = {f["frame"]: f for f in t["frames"]}
    samples = [json.loads(line) for line in (out / "samples.jsonl").read_text().splitlines()]
    assert samples
    for s in samples:
        got = np.array(s["joints_camera_m"])
        want = np.array(truth_frames[s["frame"]]["joints_camera_m"])
        p_base = (got - X[:3, 3]) @ X[:3, :3]              # the joints in the base frame
        for p_b, g, w in zip(p_base, got, want):
            # p_camera = X (p_b + w x p_b + v): d/d[w, v] = R [-[p_b]x, I]
            S = np.array([[0, -p_b[2], p_b[1]], [p_b[2], 0, -p_b[0]], [-p_b[1], p_b[0], 0]])
            J = X[:3, :3] @ np.hstack([-S, np.eye(3)])
            std = np.sqrt(np.trace(J @ cov @ J.T))
            assert np.linalg.norm(g - w) <= 4 * std, (s["frame"], np.linalg.norm(g - w), std)
