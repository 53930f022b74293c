"""The real protocol's data (real_data.py): the shipped CtRNet Panda recording, labelled RGB-only, once."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from armsight.estimator.data.real import REAL_ROOT, real_datasets, real_recordings
from armsight.labeler.dataset import read_dataset

PANDA = REAL_ROOT / "ctrnet_panda"
FRAMES = 47
WIDTH, HEIGHT = 320, 240


@pytest.fixture(scope="module")
def labelled(tmp_path_factory):
    """(folder, RealData) of the shipped recordings labelled once for this module (~4 s)."""
    folder = tmp_path_factory.mktemp("real")
    return folder, real_datasets(folder)


def test_the_shipped_recording_has_its_licence_provenance_and_a_320x240_camera():
    assert (PANDA / "LICENSE").read_text().strip()
    assert "ctrnet" in (PANDA / "PROVENANCE.md").read_text().lower()
    session = json.loads((PANDA / "session.json").read_text())
    assert session["robot"] == "panda"
    assert (session["camera"]["width"], session["camera"]["height"]) == (WIDTH, HEIGHT)
    assert (PANDA / "calibration.json").is_file()
    assert len(list((PANDA / "rgb").glob("*.png"))) == FRAMES


def test_real_recordings_lists_the_panda_recording_and_skips_incomplete_folders(tmp_path):
    assert [p.name for p in real_recordings()] == ["ctrnet_panda"]
    (tmp_path / "no_calibration").mkdir()
    (tmp_path / "no_calibration" / "session.json").write_text("{}")
    (tmp_path / "complete").mkdir()
    for name in ("session.json", "calibration.json"):
        (tmp_path / "complete" / name).write_text("{}")
    assert [p.name for p in real_recordings(tmp_path)] == ["complete"]
    with pytest.raises(FileNotFoundError, match="no real recordings"):
        real_datasets(tmp_path / "out", root=tmp_path / "no_calibration")


def test_real_datasets_labels_the_47_panda_frames_rgb_only(labelled):
    folder, data = labelled
    assert data.recordings == ("ctrnet_panda",) and data.path == folder / "dataset"
    assert len(data.key) == 16
    dataset = read_dataset(data.path)
    assert (dataset.camera["width"], dataset.camera["height"]) == (WIDTH, HEIGHT)
    samples = dataset.samples
    assert len(samples) == FRAMES
    assert {s.robot for s in samples} == {"panda"}
    assert {s.session for s in samples} == {"ctrnet_panda"}
    assert all(s.occlusion_checked is False and s.depth is None for s in samples)
    for s in samples:
        # no depth: nothing is known to be visible or occluded, only where in the frame a point is
        assert not {"visible", "occluded"} & {*s.joint_visibility, s.base_visibility}, s.id
        for (u, v), visibility in zip(s.joints_px, s.joint_visibility):
            if 0 <= u < WIDTH and 0 <= v < HEIGHT:
                assert visibility == "unknown", (s.id, u, v, visibility)
        u, v = s.base_px
        assert 0 <= u < WIDTH and 0 <= v < HEIGHT, (s.id, s.base_px)
        mask = dataset.load_mask(s)
        assert mask.shape == (HEIGHT, WIDTH) and mask.any(), s.id
        # the base projects onto (or right next to) the rendered robot
        rows, cols = np.nonzero(mask)
        assert np.min(np.hypot(cols - u, rows - v)) < 3.0, s.id


def test_real_datasets_reuses_its_labels_and_relabels_when_the_record_is_stale(labelled, tmp_path, monkeypatch):
    folder, data = labelled
    copy = tmp_path / "copy"
    shutil.copytree(folder, copy)
    record = (copy / "real.json").read_text()
    samples_mtime = (copy / "dataset" / "samples.jsonl").stat().st_mtime_ns
    calls = []
    import armsight.labeler.labelling as labelling

    monkeypatch.setattr(labelling, "label_sessions", lambda *args, **kwargs: calls.append(args))
    again = real_datasets(copy)
    assert calls == [] and again.key == data.key and again.path == copy / "dataset"
    assert (copy / "real.json").read_text() == record
    assert (copy / "dataset" / "samples.jsonl").stat().st_mtime_ns == samples_mtime
    # a record of another key (a recording or the meshes changed) labels again and records the new key
    (copy / "real.json").write_text(json.dumps({**json.loads(record), "key": "0" * 16}))
    real_datasets(copy)
    assert len(calls) == 1 and calls[0][0] == real_recordings()
    assert json.loads((copy / "real.json").read_text())["key"] == data.key
