"""Issue 13: under umask 022 every output of simulate, calibrate, label, train, evaluate and export is
0644 (files) / 0755 (folders), temporary files included once renamed into place."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from tests.estimator.conftest import estimator_threads  # noqa: F401  (the autouse fixture: one torch thread)

runner = CliRunner()
SMALL = ["--input-size", "64x53", "--batch-size", "4", "--width", "8", "--no-tune"]


@pytest.fixture()
def umask_022():
    old = os.umask(0o022)
    try:
        yield
    finally:
        os.umask(old)


def mode_offenders(root: Path) -> list[str]:
    """Every regular file not 0644 and every folder not 0755 under ``root`` (itself included); symlinks
    are skipped and not followed."""
    bad = []

    def check(path: str, want: int) -> None:
        st = os.lstat(path)
        if stat.S_ISLNK(st.st_mode):
            return
        if stat.S_IMODE(st.st_mode) != want:
            bad.append(f"{os.path.relpath(path, root.parent)}: {oct(stat.S_IMODE(st.st_mode))} (want {oct(want)})")

    check(str(root), 0o755)
    for folder, dirs, files in os.walk(root, followlinks=False):
        for d in dirs:
            check(os.path.join(folder, d), 0o755)
        for f in files:
            path = os.path.join(folder, f)
            if stat.S_ISREG(os.lstat(path).st_mode):
                check(path, 0o644)
    return bad


def invoke(*args: str):
    result = runner.invoke(app, list(args))
    assert result.exit_code == 0, f"armsight {' '.join(args)}\n{result.output}"
    return result


def test_every_cli_output_gets_the_umask_modes(tmp_path, umask_022):
    work = tmp_path / "work"          # made under the umask: every input and output lives in here
    work.mkdir()
    sim, calib, cal_over = work / "sim", work / "cal" / "calibration.json", work / "cal_overlays"
    ds, lab_over, run, rep = work / "dataset", work / "label_overlays", work / "run", work / "report"
    coco, dream = work / "export" / "coco.json", work / "dream"

    invoke("simulate", "--out", str(sim), "--frames", "5", "--capture-frames", "6", "--seed", "3",
           "--workers", "1")
    invoke("calibrate", str(sim / "calibration_capture"), "--out", str(calib), "--overlays", str(cal_over))
    invoke("label", str(sim / "session"), "--calibration", str(calib), "--out", str(ds), "--overlays",
           str(lab_over), "--workers", "1")
    invoke("train", str(ds), "--out", str(run), "--epochs", "2", "--device", "cpu", *SMALL)
    invoke("evaluate", str(run), str(ds), "--report", str(rep), "--overlays", "2", "--device", "cpu")
    invoke("export", str(ds), "--format", "coco", "--out", str(coco))
    invoke("export", str(ds), "--format", "dream", "--out", str(dream))

    for path in (sim / "session", sim / "calibration_capture", calib, cal_over, ds / "samples.jsonl", lab_over,
                 run / "checkpoint.pt", rep / "metrics.json", coco, dream):
        assert path.exists(), path
    leftovers = [str(p.relative_to(work)) for p in work.rglob("*") if ".tmp" in p.name or ".old-" in p.name]
    assert not leftovers, f"temporary files left behind: {leftovers}"
    offenders = mode_offenders(work)
    assert not offenders, f"{len(offenders)} outputs without the umask 022 modes:\n" + "\n".join(offenders)
