"""Markerless hand-eye calibration (estimator/inference/locate_camera.py) with the shipped model on a simulated UR5
recording whose true T_camera_base is known (truth.json)."""

from __future__ import annotations

import json
import shutil
import types
from pathlib import Path

import numpy as np
import pytest

from armsight.estimator.inference.locate_camera import locate_camera, write_calibration, write_overlays
from armsight.estimator.inference.recording_pose import RecordingPose
from armsight.estimator.workflows.shipped_model import BASE_MODEL
from armsight.labeler.calibration.result import load_calibration
from armsight.labeler.errors import InputError
from armsight.labeler.transforms import pose_error
from tests.conftest import truth_T_camera_base

FRAMES = 8
# measured on this recording (seed 0, 8 frames, camera 1.02 m from the base): hybrid 1.4 cm / 3.3 deg,
# pnp 1.8 cm / 5.0 deg, rigid 3.2 cm / 5.2 deg; over seeds 0-9 hybrid's median is 4 cm / 11 deg
MAX_TRANSLATION_M = 0.10
MAX_ROTATION_DEG = 10.0


@pytest.fixture(scope="module")
def recording(tmp_path_factory) -> Path:
    """An 8-frame UR5 recording (perfect colour, no calibration capture), rendered in this process."""
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    out = tmp_path_factory.mktemp("markerless") / "ur5"
    simulate_session(SimulateConfig(robot="ur5", frames=FRAMES, seed=0, capture=False, kinect=None, workers=0), out)
    return out


@pytest.fixture(scope="module")
def located(recording):
    return locate_camera(BASE_MODEL, recording / "session")


@pytest.fixture()
def session_copy(recording, tmp_path) -> Path:
    dst = tmp_path / "session"
    shutil.copytree(recording / "session", dst)
    return dst


def test_locate_camera_matches_the_simulated_truth(recording, located):
    pose, records = located
    assert pose.ok and pose.method == "hybrid", pose.reason
    t_err, r_err = pose_error(pose.T_camera_base, truth_T_camera_base(recording))
    assert t_err < MAX_TRANSLATION_M and np.degrees(r_err) < MAX_ROTATION_DEG, (t_err, np.degrees(r_err))
    assert len(pose.frames_used) == pose.frames == FRAMES
    assert len(pose.std_translation_mm) == 3 and np.all(np.isfinite(pose.std_translation_mm))
    assert len(pose.std_rotation_deg) == 3 and np.all(np.isfinite(pose.std_rotation_deg))
    assert np.isfinite(pose.reprojection_median_px) and pose.verdict in ("good", "needs more poses")
    assert [r["frame"] for r in records] == list(range(FRAMES))
    # the shipped model's validation recordings say how far poses that overlap the masks as well were off
    validation = pose.silhouette["validation"]
    assert validation["of"] == 30 and validation["iou"] == pose.silhouette["iou_after"]
    assert 0 <= validation["recordings"] <= 30
    for r in records:
        assert r["reprojection_median_px"] == pose.per_frame_median_px[r["frame"]]
        assert np.shape(r["keypoints_px"]) == (7, 2) and r["stages"] == 2


@pytest.mark.parametrize("method", ["pnp", "rigid"])
def test_the_other_methods_also_find_the_camera(recording, method):
    pose, _ = locate_camera(BASE_MODEL, recording / "session", method=method, refine=False,
                            silhouette=False)                            # the keypoint fit itself
    assert pose.ok and pose.method == method, pose.reason
    t_err, r_err = pose_error(pose.T_camera_base, truth_T_camera_base(recording))
    assert t_err < MAX_TRANSLATION_M and np.degrees(r_err) < MAX_ROTATION_DEG, (t_err, np.degrees(r_err))


def test_calibration_json_is_what_label_reads(located, tmp_path):
    pose, _ = located
    path = tmp_path / "calibration.json"
    write_calibration(pose, path)
    calib = load_calibration(path)
    assert np.allclose(calib.T_camera_base, pose.T_camera_base)
    assert calib.extra["method"] == "markerless" and calib.extra["solver"] == "hybrid"
    assert calib.extra["frames_used"] == FRAMES and calib.extra["verdict"] == pose.verdict
    assert [p.name for p in tmp_path.iterdir()] == ["calibration.json"]        # no temporary left behind
    with pytest.raises(InputError, match="already exists"):
        write_calibration(pose, path, overwrite=False)


def test_a_failed_fit_writes_nothing(tmp_path):
    path = tmp_path / "calibration.json"
    with pytest.raises(InputError, match="1 frame"):
        write_calibration(RecordingPose(False, "hybrid", "1 frame(s); a recording pose needs 2"), path)
    assert not path.exists()


def test_overlays_one_per_frame(recording, located, tmp_path):
    pose, records = located
    write_overlays(pose, recording / "session", records, tmp_path / "overlays")
    names = sorted(p.name for p in (tmp_path / "overlays").iterdir())
    assert names == [f"{i:06d}.png" for i in range(FRAMES)]


def test_images_without_a_row_are_skipped_and_listed(session_copy, monkeypatch):
    lines = (session_copy / "joints.csv").read_text().splitlines()
    (session_copy / "joints.csv").write_text("\n".join(lines[:3] + lines[4:7]) + "\n")   # frames 0 1 3 4 5
    warnings = []
    import armsight.estimator.inference.locate_camera as markerless

    def fake_fit(model, frames, camera, method):          # the network runs, the fit is not what is tested
        return RecordingPose(True, method, "", np.eye(4), len(frames), [f.frame for f in frames])

    monkeypatch.setattr(markerless, "camera_base_from_recording", fake_fit)
    pose, records = locate_camera(BASE_MODEL, session_copy, refine=False, warn=warnings.append, silhouette=False)
    assert pose.frames_used == [0, 1, 3, 4, 5]
    assert pose.frames_rejected == [{"frame": f, "reason": "no row in joints.csv"} for f in (2, 6, 7)]
    assert [r["frame"] for r in records if "skipped" in r] == [2, 6, 7]
    assert len(warnings) == 1 and "2, 6, 7" in warnings[0]


def _edit_json(path: Path, **changes) -> None:
    path.write_text(json.dumps(dict(json.loads(path.read_text()), **changes)))


def _add_joint_column(csv_path: Path) -> None:
    lines = csv_path.read_text().splitlines()
    csv_path.write_text("\n".join([lines[0] + ",q6"] + [row + ",0.0" for row in lines[1:]]) + "\n")


@pytest.mark.parametrize("damage, named", [
    (lambda s: (s / "session.json").unlink(), "session.json"),
    (lambda s: (s / "joints.csv").unlink(), "joints.csv"),
    (lambda s: _add_joint_column(s / "joints.csv"), "joints.csv"),          # 7 joint columns for the UR5
    (lambda s: (_edit_json(s / "session.json", robot="panda"), _add_joint_column(s / "joints.csv")),
     "session.json"),                                                       # a robot the model does not know
    (lambda s: _edit_json(s / "session.json", robot="ur7"), "session.json"),
    (lambda s: (s / "rgb" / "000003.png").write_bytes(b"not a png"), "000003.png"),
])
def test_bad_input_is_an_input_error_naming_the_file(session_copy, damage, named):
    damage(session_copy)
    with pytest.raises(InputError) as info:
        locate_camera(BASE_MODEL, session_copy, refine=False)
    assert named in str(info.value) and "\n" not in str(info.value), str(info.value)


def test_the_model_must_be_a_keypoint_arch_checkpoint(session_copy, monkeypatch, tmp_path):
    with pytest.raises(InputError, match="no checkpoint"):
        locate_camera(tmp_path / "no_run", session_copy)
    monkeypatch.setattr("armsight.estimator.inference.locate_camera.load_run",
                        lambda run, device: (types.SimpleNamespace(), {}))
    with pytest.raises(InputError, match="keypoint-arch"):                  # no ``arch``: the paper's m18
        locate_camera(tmp_path / "m18_run", session_copy)


def test_the_silhouette_step_uses_the_models_own_gate(session_copy, monkeypatch, tmp_path):
    import armsight.estimator.inference.locate_camera as markerless
    from armsight.estimator.evaluation.silhouette_gate import GateChoice, write_gate
    from armsight.estimator.networks.checkpoint import load_run

    gates = []

    def fake_fit(model, frames, camera, method):
        return RecordingPose(True, method, "", np.eye(4), len(frames), [f.frame for f in frames])

    def fake_silhouette(pose, kin, frames, camera, masks, **options):
        gates.append(options["min_iou"])
        return pose

    monkeypatch.setattr(markerless, "camera_base_from_recording", fake_fit)
    monkeypatch.setattr(markerless, "with_silhouette", fake_silhouette)
    tuned = tmp_path / "tuned.pt"
    shutil.copy(BASE_MODEL, tuned)
    write_gate(tuned, GateChoice(0.4, [], [], "a dataset"))
    locate_camera(BASE_MODEL, session_copy, refine=False)
    locate_camera(tuned, session_copy, refine=False)
    shipped = load_run(BASE_MODEL)[1]["silhouette_gate"]["chosen"]      # the shipped model's own gate
    assert gates == [shipped, 0.4]



def test_full_resolution_renders_the_silhouette_step_at_the_cameras_size(recording, monkeypatch):
    from armsight.estimator.inference import silhouette

    scales, refine = [], silhouette.refine_by_silhouette

    def spy(*args, **kwargs):
        scales.append(kwargs.get("scale", 0.5))
        # the scale is what is checked: a short search
        return refine(*args, **{**kwargs, "max_evaluations": 5, "coarse_evaluations": 5})

    monkeypatch.setattr(silhouette, "refine_by_silhouette", spy)
    pose, _ = locate_camera(BASE_MODEL, recording / "session", refine=False, full_resolution=True)
    assert scales == [1.0] and pose.ok and pose.silhouette is not None
    assert pose.silhouette["evaluations"] < 40          # the default's searches alone are up to 700
