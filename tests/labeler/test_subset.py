"""Dataset subsets (labeler.dataset.write_subset): some samples of a dataset, its images shared, written whole."""

from __future__ import annotations

import json

import pytest

from armsight.estimator.workflows.orchestration import subset_datasets
from armsight.labeler.dataset import recordings_subset, write_subset


def _dataset(folder, sessions, frames=3):
    (folder / "rgb").mkdir(parents=True)
    (folder / "rgb" / "x.png").write_bytes(b"png")
    meta = {"count": len(sessions) * frames, "sessions": {s: {"robot": "ur5"} for s in sessions},
            "cameras": {s: {"fx": 1.0} for s in sessions}, "name": folder.name}
    (folder / "dataset.json").write_text(json.dumps(meta))
    lines = [json.dumps({"id": f"{s}/{i:06d}", "robot": "ur5"}) for s in sessions for i in range(frames)]
    (folder / "samples.jsonl").write_text("\n".join(lines) + "\n")
    return folder


def _ids(folder):
    return [json.loads(line)["id"] for line in (folder / "samples.jsonl").read_text().splitlines()]


def test_a_recordings_subset_keeps_their_samples_sessions_and_cameras(tmp_path):
    source = _dataset(tmp_path / "corpus", ["rec_a", "rec_b", "rec_c"])
    out = recordings_subset(source, tmp_path / "sub", {"rec_a", "rec_c"})
    meta = json.loads((out / "dataset.json").read_text())
    assert _ids(out) == [f"{s}/{i:06d}" for s in ("rec_a", "rec_c") for i in range(3)]
    assert set(meta["sessions"]) == set(meta["cameras"]) == {"rec_a", "rec_c"}
    assert meta["count"] == 6 and meta["subset_of"] == str(source.resolve()) and meta["name"] == "corpus"
    assert (out / "rgb" / "x.png").read_bytes() == b"png" and (out / "rgb").is_symlink()
    assert not (out / "mask").exists()                                   # only what the source has
    # written again with other recordings: replaced whole, no leftovers
    recordings_subset(source, out, {"rec_b"})
    assert _ids(out) == [f"rec_b/{i:06d}" for i in range(3)]
    assert json.loads((out / "dataset.json").read_text())["count"] == 3


def test_a_subset_of_samples_that_cannot_be_written_leaves_nothing(tmp_path):
    source = _dataset(tmp_path / "corpus", ["rec_a"])
    with pytest.raises(json.JSONDecodeError):
        write_subset(source, tmp_path / "sub", ["not json"])
    assert not (tmp_path / "sub").exists()


def test_drawn_subsets_are_seeded_and_span_the_sources(tmp_path):
    sources = [_dataset(tmp_path / "one", ["a", "b"], frames=5), _dataset(tmp_path / "two", ["c"], frames=5)]
    first = subset_datasets(sources, 7, tmp_path / "s0", seed=0)
    again = subset_datasets(sources, 7, tmp_path / "s0_again", seed=0)
    other = subset_datasets(sources, 7, tmp_path / "s1", seed=1)
    ids = [i for f in first for i in _ids(f)]
    assert len(ids) == len(set(ids)) == 7
    assert ids == [i for f in again for i in _ids(f)]
    assert ids != [i for f in other for i in _ids(f)]
    for f in first:
        meta = json.loads((f / "dataset.json").read_text())
        assert set(meta["sessions"]) == {i.split("/")[0] for i in _ids(f)} and meta["count"] == len(_ids(f))
    everything = subset_datasets(sources, None, tmp_path / "all")
    assert sum(len(_ids(f)) for f in everything) == 15
