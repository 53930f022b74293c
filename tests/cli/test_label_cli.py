"""`armsight label` through the CLI: a good run, and every bad input giving one line, exit 2, no output."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from tests.conftest import assert_clean_failure

runner = CliRunner()


@pytest.fixture()
def case(sim_ur5, tmp_path):
    """A writable copy of the simulated session, its calibration, and where the dataset would go."""
    session = tmp_path / "session"
    shutil.copytree(sim_ur5 / "session", session)
    calib = tmp_path / "calibration.json"
    shutil.copy(sim_ur5 / "calibration_true.json", calib)
    return session, calib, tmp_path / "dataset"


def run_label(session, calib, out, *extra):
    return runner.invoke(app, ["label", str(session), "--calibration", str(calib), "--out", str(out),
                               "--workers", "1", *extra])


def test_label_writes_dataset_and_overlays(case, tmp_path):
    session, calib, out = case
    result = run_label(session, calib, out, "--overlays", str(tmp_path / "over"))
    assert result.exit_code == 0, result.output
    assert "labelled 6 frames" in result.output
    done = [line for line in result.output.splitlines() if line.startswith("labelling: 6/6, ")]  # no terminal
    assert done and done[-1].endswith(" frames/s")                                                 # with the rate
    lines = (out / "samples.jsonl").read_text().splitlines()
    assert len(lines) == 6 and json.loads(lines[0])["robot"] == "ur5"
    assert len(list((tmp_path / "over").rglob("*.png"))) == 6
    # an existing output is refused, then replaced with --overwrite
    assert run_label(session, calib, out).exit_code == 2
    assert run_label(session, calib, out, "--overwrite").exit_code == 0


def _rewrite_csv(session: Path, fn):
    lines = (session / "joints.csv").read_text().splitlines()
    (session / "joints.csv").write_text("\n".join(fn(lines)) + "\n")


def _set_value(lines, row, col, value):
    """Set joint column ``col`` (1 = q0) of ``row``, whether or not the file has a stamp column."""
    parts = lines[row].split(",")
    parts[lines[0].split(",").index("q0") + col - 1] = value
    lines[row] = ",".join(parts)
    return lines


BAD = {
    "missing session.json": (lambda s, c: (s / "session.json").unlink(), ["session.json", "not found"]),
    "malformed session.json": (lambda s, c: (s / "session.json").write_text("{robot: ur5"),
                               ["session.json", "malformed JSON"]),
    "unknown robot": (lambda s, c: (s / "session.json").write_text(
        (s / "session.json").read_text().replace('"ur5"', '"ur7"')), ["unknown robot 'ur7'", "valid: ur3"]),
    "missing calibration": (lambda s, c: c.unlink(), ["calibration.json", "not found"]),
    "malformed calibration": (lambda s, c: c.write_text("[1, 2"), ["calibration.json", "malformed JSON"]),
    "calibration not rigid": (lambda s, c: c.write_text(json.dumps({"T_camera_base": np.ones((4, 4)).tolist()})),
                              ["calibration.json", "not a rigid transform"]),
    "missing calibration key": (lambda s, c: c.write_text("{}"), ["calibration.json", "T_camera_base"]),
    "wrong column count": (lambda s, c: _rewrite_csv(s, lambda L: [L[0]] + [L[1] + ",0.1"] + L[2:]),
                           ["joints.csv", "frame 0", "7 joint values, ur5 has 6 joints"]),
    "NaN": (lambda s, c: _rewrite_csv(s, lambda L: _set_value(L, 2, 3, "nan")), ["joints.csv", "frame 1", "NaN"]),
    "outside limits": (lambda s, c: _rewrite_csv(s, lambda L: _set_value(L, 3, 1, "9.5")),
                       ["joints.csv", "frame 2", "shoulder_pan_joint", "outside its limits"]),
    "frame without image": (lambda s, c: (s / "rgb" / "000003.png").unlink(), ["000003.png", "frame 3", "missing"]),
    "image without row": (lambda s, c: shutil.copy(s / "rgb" / "000000.png", s / "rgb" / "000042.png"),
                          ["000042.png", "frame 42", "no row in joints.csv"]),
    "image of wrong size": (lambda s, c: cv2.imwrite(str(s / "rgb" / "000002.png"), np.zeros((100, 120, 3), np.uint8)),
                            ["000002.png", "frame 2", "120x100", "512x424"]),
    "depth not 16-bit": (lambda s, c: cv2.imwrite(str(s / "depth" / "000001.png"), np.zeros((424, 512), np.uint8)),
                         ["depth", "000001.png", "frame 1", "16-bit"]),
    "unreadable PNG": (lambda s, c: (s / "depth" / "000004.png").write_bytes(b"\x89PNG garbage"),
                       ["000004.png", "frame 4", "cannot read"]),
    "truncated colour PNG": (lambda s, c: (s / "rgb" / "000005.png").write_bytes(
        (s / "rgb" / "000005.png").read_bytes()[:500]), ["000005.png", "frame 5", "truncated"]),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_fails_cleanly(case, name):
    session, calib, out = case
    corrupt, words = BAD[name]
    corrupt(session, calib)
    assert_clean_failure(run_label(session, calib, out), out, *words)


@pytest.mark.parametrize("name", ["frame without image", "NaN", "depth not 16-bit", "image without row"])
def test_skip_bad_frames_skips_and_counts(case, name):
    session, calib, out = case
    BAD[name][0](session, calib)
    result = run_label(session, calib, out, "--skip-bad-frames")
    assert result.exit_code == 0, result.output
    assert "1 skipped" in result.output and "warning: skipped" in result.output
    n = len((out / "samples.jsonl").read_text().splitlines())
    assert n == (6 if name == "image without row" else 5)


def test_missing_session_folder(tmp_path, sim_ur5):
    out = tmp_path / "ds"
    result = run_label(tmp_path / "nope", sim_ur5 / "calibration_true.json", out)
    assert_clean_failure(result, out, "nope", "not found")


@pytest.mark.parametrize("fraction", ["0", "1.5", "-0.2"])
def test_mesh_fraction_outside_0_1_is_refused(case, fraction):
    session, calib, out = case
    result = run_label(session, calib, out, "--mesh-fraction", fraction)
    assert_clean_failure(result, out, "--mesh-fraction must be in (0, 1]")


def test_a_negative_occlusion_margin_is_refused_by_the_library_and_named_as_the_option(case):
    from armsight.labeler.errors import InputError
    from armsight.labeler.labelling import LabelConfig

    with pytest.raises(InputError, match="occlusion_margin_m must be >= 0"):
        LabelConfig(occlusion_margin_m=-0.01)
    session, calib, out = case
    assert_clean_failure(run_label(session, calib, out, "--occlusion-margin-m", "-0.01"), out,
                         "--occlusion-margin-m must be >= 0")
