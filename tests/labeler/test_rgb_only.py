"""Labelling without depth (RGB-only sessions, frames without a depth image) against a simulation's truth.

The recording: 4 frames of a UR5 seen from about 2 m (Kinect v2 model), a person walking between camera and
robot (frames 1 and 2 hide joints, frames 0 and 3 hide nothing) and one joint out of frame in every frame.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path
from types import SimpleNamespace

import cv2
import numpy as np
import pytest
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.camera import CameraIntrinsics
from armsight.labeler.dataset import read_dataset
from armsight.labeler.errors import InputError
from armsight.labeler.export import export_dataset
from armsight.labeler.labelling import LabelConfig, label_sessions
from armsight.labeler.render import RobotRenderer
from armsight.labeler.session import load_session

FRAMES = 4


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> Path:
    """The simulated recording (session/, truth/, truth.json, calibration_true.json)."""
    from armsight.labeler.simulate import scene as sc
    from armsight.labeler.simulate.recorder import SimulateConfig, plan_recording, write_recording

    config = SimulateConfig("ur5", frames=FRAMES, seed=10, occluder_probability=0.0, second_robot_probability=0.0,
                            off_centre_probability=1.0, distance_m=(2.0, 2.4), capture=False, workers=0)
    plan = plan_recording(config, 0)
    camera_xy = plan.scene.T_base_camera[:2, 3]
    across = np.array([-camera_xy[1], camera_xy[0]]) / np.linalg.norm(camera_xy)
    # halfway between robot and camera (beyond the Kinect's 0.5 m minimum range), crossing the view
    middle = 0.55 * camera_xy
    person = sc.PersonPath(middle - 0.6 * across, middle + 0.6 * across, 0, FRAMES - 1, 1.8, (200, 60, 40))
    plan = replace(plan, scene=replace(plan.scene, people=[person]))
    root = tmp_path_factory.mktemp("rgb_only") / "sim"
    root.mkdir()
    write_recording(plan, root)
    return root


def _T(scene: Path) -> np.ndarray:
    return np.array(json.loads((scene / "truth.json").read_text())["T_camera_base"])


def _copy_session(scene: Path, dst: Path, drop_depth: tuple[int, ...] | None = None) -> Path:
    """The session copied to ``dst``: without depth/ (``drop_depth`` None) or without those frames' depth."""
    shutil.copytree(scene / "session", dst, ignore=shutil.ignore_patterns("depth") if drop_depth is None else None)
    for frame in drop_depth or ():
        (dst / "depth" / f"{frame:06d}.png").unlink()
    return dst


@pytest.fixture(scope="module")
def with_depth(scene, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rgbd") / "dataset"
    label_sessions([scene / "session"], [_T(scene)], out, LabelConfig(workers=1))
    return out


@pytest.fixture(scope="module")
def rgb_only(scene, tmp_path_factory):
    """``armsight label`` on the session without its depth/ folder: (dataset, overlays folder, CLI result)."""
    tmp = tmp_path_factory.mktemp("rgb")
    session = _copy_session(scene, tmp / "session")
    out, overlays = tmp / "dataset", tmp / "overlays"
    result = CliRunner().invoke(app, ["label", str(session), "--calibration", str(scene / "calibration_true.json"),
                                      "--out", str(out), "--workers", "1", "--overlays", str(overlays)])
    return out, overlays, result


def _truth_occluded(scene: Path, frame: dict) -> list[bool | None]:
    """Per joint: the truth's robot silhouette covers its pixel but something else is seen there (None: off
    the image)."""
    visible = cv2.imread(str(scene / frame["mask"]), cv2.IMREAD_UNCHANGED) > 0
    full = cv2.imread(str(scene / frame["full_mask"]), cv2.IMREAD_UNCHANGED) > 0
    out = []
    for u, v in np.round(frame["joints_px"]).astype(int):
        inside = 0 <= u < full.shape[1] and 0 <= v < full.shape[0]
        out.append(bool(full[v, u] and not visible[v, u]) if inside else None)
    return out


def test_with_depth_occlusion_is_checked_and_matches_truth(scene, with_depth):
    truth = json.loads((scene / "truth.json").read_text())["frames"]
    ds = read_dataset(with_depth)
    assert len(ds.samples) == FRAMES and all(s.occlusion_checked for s in ds.samples)
    assert all(s.depth is not None for s in ds.samples)
    for s, t in zip(ds.samples, truth):
        expected = ["out_of_frame" if o is None else "occluded" if o else "visible" for o in _truth_occluded(scene, t)]
        assert s.joint_visibility == expected, (s.frame, s.joint_visibility, expected)
    vis = [v for s in ds.samples for v in s.joint_visibility]
    assert vis.count("occluded") >= 3 and "out_of_frame" in vis and "unknown" not in vis


def test_rgb_only_keeps_the_rendered_mask_and_calls_in_frame_points_unknown(scene, with_depth, rgb_only, ur5_model):
    """Without depth nothing is cut: each mask is exactly the labeller's rendering (the truth's whole
    silhouette, occluded pixels included); in-frame points are 'unknown', out-of-frame ones still
    'out_of_frame'; positions are those labelled with depth, bit for bit."""
    out, _, result = rgb_only
    assert result.exit_code == 0, result.output
    rgbd, rgb = read_dataset(with_depth), read_dataset(out)
    truth = json.loads((scene / "truth.json").read_text())["frames"]
    session = load_session(scene / "session", need_depth=False)
    renderer = RobotRenderer(ur5_model, session.camera)
    try:
        rendered = [renderer.render(_T(scene), ur5_model.fk(f.q).T_base_geometries)[1] for f in session.frames]
    finally:
        renderer.close()
    occluded_kept = 0
    for a, b, t, mask_r in zip(rgbd.samples, rgb.samples, truth, rendered):
        assert (a.id, a.frame) == (b.id, b.frame)
        assert b.occlusion_checked is False and b.depth is None
        mask = rgb.load_mask(b)
        assert np.array_equal(mask, mask_r)
        full = cv2.imread(str(scene / t["full_mask"]), cv2.IMREAD_UNCHANGED) > 0
        assert (mask & full).sum() / (mask | full).sum() >= 0.98
        cut = rgbd.load_mask(a)
        assert not (cut & ~mask).any()                      # depth only ever removes pixels
        occluded_kept += int((mask & ~cut).sum())
        assert b.joint_visibility == ["out_of_frame" if v == "out_of_frame" else "unknown" for v in a.joint_visibility]
        assert b.base_visibility == ("out_of_frame" if a.base_visibility == "out_of_frame" else "unknown")
        assert (b.joints_px, b.joints_camera_m, b.base_px, b.base_camera_m, b.q) == \
            (a.joints_px, a.joints_camera_m, a.base_px, a.base_camera_m, a.q)
    assert occluded_kept > 1000             # the person's pixels over the robot in frames 1 and 2
    vis = {v for s in rgb.samples for v in s.joint_visibility}
    assert vis == {"unknown", "out_of_frame"}


def test_label_cli_accepts_a_session_without_depth(rgb_only):
    out, overlays, result = rgb_only
    assert result.exit_code == 0, result.output
    notes = [line for line in result.output.splitlines() if line.startswith("note:")]
    assert len(notes) == 1 and f"occlusion unknown for {FRAMES} of {FRAMES} frames" in notes[0], result.output
    assert f"labelled {FRAMES} frames" in result.output
    assert len((out / "samples.jsonl").read_text().splitlines()) == FRAMES
    assert not (out / "depth").exists()
    assert len(list(overlays.rglob("*.png"))) == FRAMES


def test_mixed_session_labels_each_frame_by_what_it_has(scene, with_depth, rgb_only, tmp_path):
    """Frames 1 and 3 lose their depth image: they are labelled as in the RGB-only run, the others as in the
    run with depth (the whole sample record the same)."""
    session = _copy_session(scene, tmp_path / "session", drop_depth=(1, 3))
    stats = label_sessions([session], [_T(scene)], tmp_path / "ds", LabelConfig(workers=1))
    assert stats.frames == FRAMES and stats.frames_without_depth == 2
    mixed = read_dataset(tmp_path / "ds")
    rgbd, rgb = read_dataset(with_depth), read_dataset(rgb_only[0])
    for s, a, b in zip(mixed.samples, rgbd.samples, rgb.samples):
        source, expected = (rgb, b) if s.frame in (1, 3) else (rgbd, a)
        assert s.to_json() == expected.to_json(), s.frame
        assert np.array_equal(mixed.load_mask(s), source.load_mask(expected))


def test_dataset_written_before_the_flag_reads_as_checked(with_depth, tmp_path):
    old = tmp_path / "old"
    old.mkdir()
    shutil.copy(with_depth / "dataset.json", old)
    lines = [json.loads(line) for line in (with_depth / "samples.jsonl").read_text().splitlines()]
    for d in lines:
        del d["occlusion_checked"]
    (old / "samples.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    ds = read_dataset(old)
    assert len(ds.samples) == FRAMES and all(s.occlusion_checked is True for s in ds.samples)
    lines[2]["occlusion_checked"] = "no"
    (old / "samples.jsonl").write_text("".join(json.dumps(d) + "\n" for d in lines))
    with pytest.raises(InputError, match=r"samples\.jsonl.*line 3 .*'occlusion_checked' must be true or false"):
        read_dataset(old)


def test_export_of_an_rgb_only_dataset(rgb_only, tmp_path):
    """COCO: unknown keypoints are v = 2 (labelled, position exact) with the strings and the flag beside;
    DREAM: keypoints 'unknown', the robot counted as seen, the flag on the object and in the armsight key."""
    out = rgb_only[0]
    ds = read_dataset(out)
    coco = COCO(str(export_dataset(out, "coco", tmp_path / "coco.json")))
    anns = sorted(coco.loadAnns(coco.getAnnIds()), key=lambda a: a["image_id"])
    assert len(anns) == FRAMES
    for ann, s in zip(anns, ds.samples):
        vis = [s.base_visibility] + s.joint_visibility
        assert ann["keypoints_visibility"] == vis and ann["occlusion_checked"] is False
        assert ann["keypoints"][2::3] == [0 if v == "out_of_frame" else 2 for v in vis]
        assert ann["num_keypoints"] == sum(v == "unknown" for v in vis)
        rle = dict(ann["segmentation"], counts=ann["segmentation"]["counts"].encode("ascii"))
        assert np.array_equal(mask_utils.decode(rle).astype(bool), ds.load_mask(s))

    dream = export_dataset(out, "dream", tmp_path / "dream")
    for n, s in enumerate(ds.samples):
        frame = json.loads((dream / f"{n:06d}.json").read_text())
        obj = frame["objects"][0]
        kp_vis = [kp["visibility"] for kp in obj["keypoints"]]
        assert set(kp_vis) <= {"unknown", "out_of_frame"} and "unknown" in kp_vis
        assert obj["visibility"] == 1 and obj["occlusion_checked"] is False
        assert frame["armsight"]["occlusion_checked"] is False
        assert (dream / f"{n:06d}.rgb.png").is_file() and (dream / f"{n:06d}.cs.png").is_file()


def test_training_targets_use_unknown_like_any_in_frame_point(with_depth, rgb_only, tmp_path):
    """estimator.data: an 'unknown' keypoint gets the same pixel, keypoint_valid and 3D targets as the same
    keypoint labelled with depth (visible or occluded); an unrecognised visibility string is refused."""
    from armsight.estimator.data.augment import keypoints_px_of
    from armsight.estimator.data.datasets import keypoint_targets, load_datasets

    items = [load_datasets([path]).items for path in (with_depth, rgb_only[0])]
    for a, b in zip(*items):
        in_frame = np.array([v != "out_of_frame" for v in [b.sample.base_visibility] + b.sample.joint_visibility])
        px_a, px_b = keypoints_px_of(a.sample), keypoints_px_of(b.sample)
        assert np.array_equal(np.isfinite(px_b).all(axis=1), in_frame)
        np.testing.assert_array_equal(px_a, px_b)
        targets = []
        for it in (a, b):
            s = it.sample
            ts = SimpleNamespace(camera=CameraIntrinsics.from_json(it.camera()),
                                 points_camera_m=np.vstack([s.base_camera_m, s.joints_camera_m]),
                                 visibility=[s.base_visibility] + s.joint_visibility)
            targets.append(keypoint_targets(ts, 8, reach_m=0.85))
        assert targets[1]["keypoint_valid"][:7].numpy().tolist() == in_frame.tolist()
        for key in ("keypoints_px", "keypoint_valid", "keypoint_present", "points_camera_m"):
            assert np.array_equal(targets[0][key].numpy(), targets[1][key].numpy()), key

    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(rgb_only[0] / "dataset.json", bad)
    lines = (rgb_only[0] / "samples.jsonl").read_text().splitlines()
    (bad / "samples.jsonl").write_text(lines[0].replace('"unknown"', '"maybe"', 1) + "\n")
    with pytest.raises(InputError, match=r"samples\.jsonl line 1: visibility 'maybe' is not one of visible, "
                                         r"occluded, unknown, out_of_frame"):
        load_datasets([bad], check_files=False)


def test_contact_sheet_and_truth_report_of_an_rgb_only_dataset(scene, rgb_only):
    from armsight.labeler.contact_sheet import contact_sheet
    from armsight.labeler.truth import compare_to_truth

    out = rgb_only[0]
    sheet = contact_sheet(out, count=FRAMES, columns=2, tile_px=(256, 212))
    assert sheet.shape == (2 * 212, 2 * 256, 3)
    report = compare_to_truth(out, scene / "truth.json")
    vis = [v for s in read_dataset(out).samples for v in s.joint_visibility]
    assert report["joints_unknown"] == vis.count("unknown") > 0
    assert report["joints_visible"] == report["joints_occluded"] == 0
    assert report["joint_error_max_mm"] < 1.0
