"""The labelling job's worker pool: the first failure or Ctrl-C stops it at once and leaves no output.

Kept apart from test_frame_labels.py: the spawned workers import this module (for ``_recording_worker``), so it
imports little."""

from __future__ import annotations

import os
import re
import shutil
import time
from pathlib import Path

import pytest

from armsight.labeler import labelling
from armsight.labeler.errors import InputError
from armsight.labeler.labelling import LabelConfig, label_sessions
from tests.conftest import truth_T_camera_base

_CHUNK_LOG = "ARMSIGHT_TEST_CHUNK_LOG"
_REAL_WORKER = labelling._label_chunk_in_worker


def _recording_worker(job):
    """The pool's chunk function (runs in the workers): logs each chunk's start and end to the file named by
    $ARMSIGHT_TEST_CHUNK_LOG, and holds chunk 0 back, as a slow chunk, until no chunk has started for 1.5 s
    after chunk 1 ended (a run that waits for chunks in order labels everything else meanwhile)."""
    log = Path(os.environ[_CHUNK_LOG])
    first = job.frames[0].index
    _append(log, f"start {first}")
    if first == 0:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 60 and not ("end 1\n" in log.read_text()
                                                   and time.time() - log.stat().st_mtime > 1.5):
            time.sleep(0.05)
    try:
        return _REAL_WORKER(job)
    finally:
        _append(log, f"end {first}")


def _append(path: Path, line: str) -> None:
    with open(path, "a") as fh:
        fh.write(line + "\n")


def _long_session(sim: Path, dst: Path, n: int) -> Path:
    """A copy of the simulated session with its 6 frames repeated to ``n``."""
    src = sim / "session"
    (dst / "rgb").mkdir(parents=True)
    (dst / "depth").mkdir()
    shutil.copy(src / "session.json", dst)
    lines = (src / "joints.csv").read_text().splitlines()
    rows = [lines[0]]
    for k in range(n):
        rows.append(",".join([str(k), f"{k / 30:.6f}"] + lines[1 + k % 6].split(",")[2:]))
        for kind in ("rgb", "depth"):
            shutil.copy(src / kind / f"{k % 6:06d}.png", dst / kind / f"{k:06d}.png")
    (dst / "joints.csv").write_text("\n".join(rows) + "\n")
    return dst


def _interrupt(done, total):
    raise KeyboardInterrupt


@pytest.mark.parametrize("failure", ["bad frame", "ctrl-c"])
def test_first_failure_stops_the_workers_and_leaves_nothing(failure, sim_ur5, tmp_path, monkeypatch):
    """A bad frame in chunk 1 (or Ctrl-C as the first chunk finishes) while chunk 0 is still running stops
    the run at once: the other chunks are not labelled, and no output or temporary folder is left."""
    n = 48
    session = _long_session(sim_ur5, tmp_path / "session", n)
    log = tmp_path / "chunks.log"
    log.touch()
    monkeypatch.setenv(_CHUNK_LOG, str(log))
    monkeypatch.setattr(labelling, "_label_chunk_in_worker", _recording_worker)
    bad = session / "depth" / "000001.png"
    if failure == "bad frame":
        bad.write_bytes(b"\x89PNG garbage")
    out = tmp_path / "ds"
    expected = pytest.raises(InputError, match=re.escape(f"{bad} (frame 1)")) if failure == "bad frame" else \
        pytest.raises(KeyboardInterrupt)
    with expected:
        label_sessions([session], [truth_T_camera_base(sim_ur5)], out, LabelConfig(workers=2, chunk_frames=1),
                       progress=_interrupt if failure == "ctrl-c" else None)
    started = [line for line in log.read_text().splitlines() if line.startswith("start")]
    assert len(started) <= n // 4, started
    assert not out.exists()
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ds.tmp")]
