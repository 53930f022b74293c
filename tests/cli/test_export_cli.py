"""`armsight export` and `armsight robots` through the CLI."""

from __future__ import annotations

import json

from typer.testing import CliRunner

from cli.main import app
from labeler.labelling import LabelConfig, label_sessions
from tests.conftest import truth_T_camera_base

runner = CliRunner()


def test_export_coco_and_dream_from_labelled_session(sim_ur5, tmp_path):
    ds = tmp_path / "ds"
    label_sessions([sim_ur5 / "session"], [truth_T_camera_base(sim_ur5)], ds, LabelConfig(workers=1))
    res = runner.invoke(app, ["export", str(ds), "--format", "coco", "--out", str(tmp_path / "coco.json")])
    assert res.exit_code == 0, res.output
    coco = json.loads((tmp_path / "coco.json").read_text())
    assert len(coco["annotations"]) == 6 and coco["categories"][0]["keypoints"][1] == "shoulder_pan_joint"
    res = runner.invoke(app, ["export", str(ds), "--format", "dream", "--out", str(tmp_path / "dream")])
    assert res.exit_code == 0 and (tmp_path / "dream" / "_camera_settings.json").is_file()
    again = runner.invoke(app, ["export", str(ds), "--format", "coco", "--out", str(tmp_path / "coco.json")])
    assert again.exit_code == 2 and "already exists" in again.output


def test_export_bad_input(tmp_path):
    res = runner.invoke(app, ["export", str(tmp_path), "--format", "coco", "--out", str(tmp_path / "x.json")])
    assert res.exit_code == 2 and "dataset.json not found" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["export", str(tmp_path), "--format", "yolo", "--out", str(tmp_path / "x")])
    assert res.exit_code == 2 and "coco, dream" in res.output


def test_robots_lists_registry():
    res = runner.invoke(app, ["robots"])
    assert res.exit_code == 0
    assert "iiwa" in res.output and "lbr_iiwa_link_7" in res.output and "tool0" in res.output
