"""Task outputs as parts (labeler/parts.py) and a resumable output folder (dataset.atomic_folder(resume=...)):
a part is whole or absent, made once, merged at its relative paths; a failed run keeps what it finished for
the next run with the same key only. No engine here: the Ray engine's tests are tests/test_ray_engine.py."""

from __future__ import annotations

import pytest

from armsight.labeler.dataset import atomic_folder, partial_folder
from armsight.labeler.parts import (
    clear_dead_attempts,
    dead_attempts,
    fingerprint,
    make_part,
    merge_parts,
    stored_result,
)


def _writer(calls: list, fail_after: int | None = None):
    def make(folder):
        calls.append(folder)
        for k in range(3):
            if fail_after is not None and k == fail_after:
                raise RuntimeError("worker lost")
            (folder / "rgb" / "s").mkdir(parents=True, exist_ok=True)
            (folder / "rgb" / "s" / f"{k}.png").write_bytes(bytes([k]) * 10)
        return {"frames": 3}
    return make


def test_a_part_is_whole_or_absent_and_made_once(tmp_path):
    parts = tmp_path / "parts"
    parts.mkdir()
    calls = []
    with pytest.raises(RuntimeError, match="worker lost"):
        make_part(parts, "p0", _writer(calls, fail_after=2))
    assert stored_result(parts, "p0") is None and not (parts / "p0").exists()
    assert list(parts.iterdir()) == []                      # an error cleans up after itself
    assert make_part(parts, "p0", _writer(calls)) == {"frames": 3}
    assert make_part(parts, "p0", _writer(calls)) == {"frames": 3}   # there: not made again
    assert len(calls) == 2 and stored_result(parts, "p0") == {"frames": 3}
    assert sorted(p.name for p in (parts / "p0" / "rgb" / "s").iterdir()) == ["0.png", "1.png", "2.png"]


def test_an_incomplete_result_is_not_kept(tmp_path):
    calls = []
    assert make_part(tmp_path, "p0", _writer(calls), complete=lambda r: False) == {"frames": 3}
    assert list(tmp_path.iterdir()) == []
    make_part(tmp_path, "p0", _writer(calls))
    assert len(calls) == 2


def test_an_attempt_that_finishes_second_gets_the_first_one_s_part(tmp_path):
    first = []

    def racing(folder):
        make_part(tmp_path, "p0", _writer(first))      # another attempt finishes meanwhile
        (folder / "other.txt").write_text("second")
        return {"frames": -1}

    assert make_part(tmp_path, "p0", racing) == {"frames": 3}
    assert not (tmp_path / "p0" / "other.txt").exists() and [p.name for p in tmp_path.iterdir()] == ["p0"]


def test_died_attempts_are_counted_and_merge_moves_files_into_place(tmp_path):
    parts, dest = tmp_path / "ds" / ".parts", tmp_path / "ds"
    parts.mkdir(parents=True)
    make_part(parts, "a", _writer([]))
    (parts / ".b.tmp-x1").mkdir()                     # what a killed worker left
    (parts / ".b.tmp-x1" / "half.png").write_bytes(b"\x89PN")
    assert dead_attempts(parts) == 1

    def other(folder):
        (folder / "rgb" / "t").mkdir(parents=True)
        (folder / "rgb" / "t" / "0.png").write_bytes(b"t")
        (folder / "rgb" / "s").mkdir()
        (folder / "rgb" / "s" / "9.png").write_bytes(b"s9")  # a second part of session s
        return 1

    make_part(parts, "b", other)
    merge_parts(parts, ["a", "b"], dest)
    assert not parts.exists()
    assert sorted(str(p.relative_to(dest)) for p in dest.rglob("*") if p.is_file()) == \
        ["rgb/s/0.png", "rgb/s/1.png", "rgb/s/2.png", "rgb/s/9.png", "rgb/t/0.png"]
    clear_dead_attempts(tmp_path / "absent")          # nothing to do is fine


def test_a_missing_parts_folder_says_the_output_must_be_shared(tmp_path):
    with pytest.raises(ValueError, match="every worker mounts at the same path"):
        make_part(tmp_path / "not-here", "p0", _writer([]))


def test_a_resumable_folder_survives_an_error_for_the_same_key_only(tmp_path):
    out = tmp_path / "ds"
    key = fingerprint({"seed": 1})
    assert key == fingerprint({"seed": 1}) != fingerprint({"seed": 2})
    with pytest.raises(RuntimeError):
        with atomic_folder(out, resume=key) as tmp:
            assert tmp == partial_folder(out)
            (tmp / "done.txt").write_text("kept")
            raise RuntimeError("cluster lost")
    assert not out.exists() and (partial_folder(out) / "done.txt").read_text() == "kept"
    with atomic_folder(out, resume=key) as tmp:
        assert (tmp / "done.txt").read_text() == "kept"
        (tmp / "more.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["done.txt", "more.txt"]   # the key file is gone
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ds"]
    with pytest.raises(RuntimeError):
        with atomic_folder(tmp_path / "ds2", resume=key) as tmp:
            (tmp / "old.txt").write_text("x")
            raise RuntimeError
    with atomic_folder(tmp_path / "ds2", resume=fingerprint({"seed": 2})) as tmp:
        assert list(p.name for p in tmp.iterdir() if not p.name.startswith(".")) == []   # another key: afresh
