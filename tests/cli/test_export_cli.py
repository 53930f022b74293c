"""`armsight export` and `armsight robots` through the CLI."""

from __future__ import annotations

import filecmp
import json

import cv2
import numpy as np
import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.labelling import LabelConfig, label_sessions
from tests.conftest import assert_choice_refused, truth_T_camera_base

runner = CliRunner()


@pytest.fixture(scope="module")
def labelled(sim_ur5, tmp_path_factory):
    """The simulated session (Kinect v2 preset: lens distortion) labelled into a dataset."""
    ds = tmp_path_factory.mktemp("labelled") / "ds"
    label_sessions([sim_ur5 / "session"], [truth_T_camera_base(sim_ur5)], ds, LabelConfig(workers=1))
    return ds


def test_export_coco_and_dream_from_labelled_session(labelled, tmp_path):
    ds = labelled
    res = runner.invoke(app, ["export", str(ds), "--format", "coco", "--out", str(tmp_path / "coco.json")])
    assert res.exit_code == 0, res.output
    coco = json.loads((tmp_path / "coco.json").read_text())
    assert len(coco["annotations"]) == 6 and coco["categories"][0]["keypoints"][1] == "shoulder_pan_joint"
    res = runner.invoke(app, ["export", str(ds), "--format", "dream", "--out", str(tmp_path / "dream")])
    assert res.exit_code == 0 and (tmp_path / "dream" / "_camera_settings.json").is_file()
    again = runner.invoke(app, ["export", str(ds), "--format", "coco", "--out", str(tmp_path / "coco.json")])
    assert again.exit_code == 2 and "already exists" in again.output


def _read_like_dream(folder):
    """K and resolution from ``_camera_settings.json`` and per frame ``objects[0]`` keypoints, as
    NVlabs/DREAM's ``load_camera_intrinsics`` / ``load_image_resolution`` / ``load_keypoints`` read them."""
    cam = json.loads((folder / "_camera_settings.json").read_text())["camera_settings"][0]
    k = cam["intrinsic_settings"]
    K = np.array([[k["fx"], 0.0, k["cx"]], [0.0, k["fy"], k["cy"]], [0.0, 0.0, 1.0]])
    size = (cam["captured_image_size"]["width"], cam["captured_image_size"]["height"])
    frames = {p.stem: json.loads(p.read_text()) for p in sorted(folder.glob("[0-9]*.json"))}
    return K, size, frames


def _max_pinhole_deviation_px(K, frames):
    worst = 0.0
    for frame in frames.values():
        for kp in frame["objects"][0]["keypoints"]:
            xyz = np.array(kp["location"], float)
            if xyz[2] > 0:
                uv = (K @ xyz)[:2] / xyz[2]
                worst = max(worst, float(np.abs(uv - np.array(kp["projected_location"])).max()))
    return worst


def test_export_dream_undistorts_kinect(labelled, tmp_path):
    camera = json.loads((labelled / "dataset.json").read_text())["camera"]
    assert any(camera["distortion"])
    res = runner.invoke(app, ["export", str(labelled), "--format", "dream", "--out", str(tmp_path / "dream")])
    assert res.exit_code == 0, res.output
    K, size, frames = _read_like_dream(tmp_path / "dream")
    assert size == (camera["width"], camera["height"])
    assert (K[0, 0], K[1, 1], K[0, 2], K[1, 2]) == (camera["fx"], camera["fy"], camera["cx"], camera["cy"])
    assert len(frames) == 6 and _max_pinhole_deviation_px(K, frames) < 0.01
    visible = 0
    for name, frame in frames.items():
        mask = cv2.imread(str(tmp_path / "dream" / f"{name}.cs.png"), cv2.IMREAD_UNCHANGED)
        rgb = cv2.imread(str(tmp_path / "dream" / f"{name}.rgb.png"), cv2.IMREAD_UNCHANGED)
        assert mask.shape == rgb.shape[:2] == (size[1], size[0]) and set(np.unique(mask)) <= {0, 255}
        dist = cv2.distanceTransform((mask <= 127).astype(np.uint8), cv2.DIST_L2, 5)
        for kp in frame["objects"][0]["keypoints"]:
            u, v = kp["projected_location"]
            if kp["visibility"] != "out_of_frame":
                assert -0.5 <= u < size[0] - 0.5 and -0.5 <= v < size[1] - 0.5, kp
            if kp["visibility"] == "visible":
                visible += 1
                assert dist[int(round(v)), int(round(u))] <= 2.0, (name, kp["name"])
        vis = [kp["visibility"] for kp in frame["objects"][0]["keypoints"]]
        assert frame["objects"][0]["visibility"] == int("visible" in vis)
    assert visible >= 20

    res = runner.invoke(app, ["export", str(labelled), "--format", "dream", "--keep-distortion",
                              "--out", str(tmp_path / "raw")])
    assert res.exit_code == 0, res.output
    K, _, frames = _read_like_dream(tmp_path / "raw")
    assert _max_pinhole_deviation_px(K, frames) > 0.5        # 1.23 px: the distortion left in
    samples = [json.loads(line) for line in (labelled / "samples.jsonl").read_text().splitlines()]
    for (name, frame), s in zip(frames.items(), samples):
        assert filecmp.cmp(tmp_path / "raw" / f"{name}.rgb.png", labelled / s["rgb"], shallow=False)
        assert filecmp.cmp(tmp_path / "raw" / f"{name}.cs.png", labelled / s["mask"], shallow=False)
        assert frame["objects"][0]["keypoints"][1]["projected_location"] == s["joints_px"][0]


def test_export_bad_input(tmp_path):
    res = runner.invoke(app, ["export", str(tmp_path), "--format", "coco", "--out", str(tmp_path / "x.json")])
    assert res.exit_code == 2 and "dataset.json not found" in res.output and "Traceback" not in res.output
    res = runner.invoke(app, ["export", str(tmp_path), "--format", "yolo", "--out", str(tmp_path / "x")])
    assert_choice_refused(res, tmp_path / "x", "yolo", "coco", "dream")
    res = runner.invoke(app, ["export", str(tmp_path), "--format", "COCO", "--out", str(tmp_path / "x.json")])
    assert res.exit_code == 2 and "dataset.json not found" in res.output     # the format's case does not matter


def test_robots_lists_registry():
    res = runner.invoke(app, ["robots"])
    assert res.exit_code == 0
    assert "iiwa" in res.output and "lbr_iiwa_link_7" in res.output and "tool0" in res.output
