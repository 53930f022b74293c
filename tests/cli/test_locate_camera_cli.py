"""`armsight locate-camera` through the CLI on a simulated UR5 recording with the shipped model; bad input is
one line on stderr, exit 2 and no calibration.json."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.locate_camera_cmd import Method
from armsight.cli.main import app
from armsight.estimator.inference.recording_pose import METHODS
from armsight.estimator.inference.silhouette import validation_note
from armsight.labeler.calibration.result import load_calibration
from armsight.labeler.transforms import pose_error
from tests.conftest import assert_clean_failure, truth_T_camera_base

runner = CliRunner()
FRAMES = 5


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    out = tmp_path_factory.mktemp("locate_cli") / "ur5"
    simulate_session(SimulateConfig(robot="ur5", frames=FRAMES, seed=0, capture=False, kinect=None, workers=0), out)
    return out


def test_methods_are_the_library_s():
    assert [m.value for m in Method] == list(METHODS)


def test_locate_camera_writes_calibration_json(recording, tmp_path):
    out = tmp_path / "calibration.json"
    result = runner.invoke(app, ["locate-camera", str(recording / "session"), "--out", str(out), "--overlays",
                                 str(tmp_path / "overlays")])
    assert result.exit_code == 0, result.output
    assert f"wrote {out}" in result.output and "T_camera_base translation" in result.output
    calib = load_calibration(out)
    validation = calib.extra["silhouette"]["validation"]
    assert validation["of"] == 30                                  # the shipped model's validation recordings
    assert validation_note(validation) in result.output           # the trust figure printed is the file's
    assert calib.extra["method"] == "markerless" and calib.extra["frames_used"] == FRAMES
    assert np.all(np.isfinite(calib.extra["std_translation_mm"]))
    t_err, _ = pose_error(calib.T_camera_base, truth_T_camera_base(recording))
    assert t_err < 0.15, t_err                          # measured 3.1 cm (hybrid, these 5 frames)
    assert len(list((tmp_path / "overlays").glob("*.png"))) == FRAMES
    # an existing --out is kept without --overwrite, replaced with it
    before = out.read_text()
    again = runner.invoke(app, ["locate-camera", str(recording / "session"), "-o", str(out), "--no-refine"])
    assert again.exit_code == 2 and "already exists" in again.output and out.read_text() == before
    again = runner.invoke(app, ["locate-camera", str(recording / "session"), "-o", str(out), "--no-refine",
                                "--method", "pnp", "--overwrite", "--no-silhouette"])
    assert again.exit_code == 0, again.output
    assert json.loads(out.read_text())["solver"] == "pnp"


@pytest.mark.parametrize("damage, named", [
    (lambda s: (s / "session.json").unlink(), "session.json"),
    (lambda s: (s / "joints.csv").unlink(), "joints.csv"),
    (lambda s: (s / "joints.csv").write_text("frame,q0,q1,q2\n0,0,0,0\n"), "joints.csv"),
])
def test_bad_input_is_one_line_and_writes_nothing(recording, tmp_path, damage, named):
    session = tmp_path / "session"
    shutil.copytree(recording / "session", session)
    damage(session)
    out = tmp_path / "calibration.json"
    result = runner.invoke(app, ["locate-camera", str(session), "--out", str(out)])
    assert_clean_failure(result, out, named)
    assert len(result.output.strip().splitlines()) == 1, result.output        # no progress bar before it
