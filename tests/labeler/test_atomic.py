"""Atomic outputs (issue 13, item 1): the modes the umask gives, a safe overwrite, nothing left behind."""

from __future__ import annotations

import os
import stat

import pytest

from armsight.labeler.dataset import atomic_file, atomic_folder


@pytest.fixture()
def umask_022():
    old = os.umask(0o022)
    yield
    os.umask(old)


def mode(path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_files_and_folders_get_the_umask_modes(tmp_path, umask_022):
    with atomic_file(tmp_path / "calibration.json") as tmp:
        tmp.write_text("{}")
    assert mode(tmp_path / "calibration.json") == 0o644
    with atomic_folder(tmp_path / "report") as tmp:
        (tmp / "metrics.json").write_text("{}")
        (tmp / "plots").mkdir()
    assert mode(tmp_path / "report") == 0o755
    assert mode(tmp_path / "report" / "metrics.json") == 0o644 and mode(tmp_path / "report" / "plots") == 0o755
    os.umask(0o077)
    with atomic_file(tmp_path / "private.json") as tmp:
        tmp.write_text("{}")
    assert mode(tmp_path / "private.json") == 0o600


def test_overwriting_a_folder_replaces_it_whole_and_leaves_nothing_aside(tmp_path, umask_022):
    out = tmp_path / "run"
    with atomic_folder(out) as tmp:
        (tmp / "old.txt").write_text("old")
    with atomic_folder(out, overwrite=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in out.iterdir()) == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_a_failed_swap_keeps_the_old_output(tmp_path, monkeypatch, umask_022):
    import armsight.labeler.dataset as ds

    out = tmp_path / "run"
    with atomic_folder(out) as tmp:
        (tmp / "old.txt").write_text("old")
    real_replace = os.replace

    def failing(src, dst):
        if ".tmp-" in str(src):
            raise OSError("disk full")
        return real_replace(src, dst)

    monkeypatch.setattr(ds, "_exchange", lambda a, b: False)      # the two-step path
    monkeypatch.setattr(ds.os, "replace", failing)
    with pytest.raises(OSError, match="disk full"):
        with atomic_folder(out, overwrite=True) as tmp:
            (tmp / "new.txt").write_text("new")
    assert (out / "old.txt").read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["run"]


def test_an_error_inside_leaves_no_file(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_file(tmp_path / "c.pt") as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert list(tmp_path.iterdir()) == []


def test_an_image_that_cannot_be_written_is_named(tmp_path):
    import numpy as np

    from armsight.labeler.dataset import write_image
    from armsight.labeler.errors import InputError

    with pytest.raises(InputError, match="cannot write image") as info:
        write_image(tmp_path / "missing_folder" / "a.png", np.zeros((4, 4), np.uint8))
    assert "missing_folder" in str(info.value)
    write_image(tmp_path / "a.png", np.zeros((4, 4), np.uint8))
    assert (tmp_path / "a.png").stat().st_size > 0


def test_checked_writers_write_what_cv2_imwrite_writes(tmp_path):
    """write_image and write_mask only add the failure check: the bytes are cv2's own (docs/formats.md PNGs)."""
    import cv2
    import numpy as np

    from armsight.labeler.dataset import write_image, write_mask
    from armsight.labeler.errors import InputError

    rgb = np.random.default_rng(0).integers(0, 255, (12, 16, 3), dtype=np.uint8)
    mask = rgb[..., 0] > 127
    write_image(tmp_path / "rgb.png", rgb)
    write_mask(tmp_path / "sub" / "mask.png", mask)
    assert (tmp_path / "rgb.png").read_bytes() == cv2.imencode(".png", rgb)[1].tobytes()
    assert (tmp_path / "sub" / "mask.png").read_bytes() == cv2.imencode(
        ".png", mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()
    with pytest.raises(InputError, match="cannot write image"):
        write_mask(tmp_path / "mask.unknown_extension", mask)
