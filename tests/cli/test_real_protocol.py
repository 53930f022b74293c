"""`armsight evaluate RUN --real`: the real protocol on the shipped real photos, through the CLI."""

from __future__ import annotations

import functools
import json
import shutil
from pathlib import Path

import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from tests.estimator.conftest import estimator_threads  # noqa: F401  (the autouse fixture: one torch thread)

runner = CliRunner()
PANDA = Path(__file__).resolve().parents[2] / "calibration_data" / "models" / "panda.pt"


FRAMES = 6


@pytest.fixture
def few_real_frames(tmp_path, monkeypatch) -> Path:
    """The shipped real recording cut to its first FRAMES frames (the whole CLI path, a seventh of the time)."""
    from armsight.estimator.data import real as real_data

    src = real_data.REAL_ROOT / "ctrnet_panda"
    dst = tmp_path / "real" / "ctrnet_panda"
    (dst / "rgb").mkdir(parents=True)
    for name in ("session.json", "calibration.json", "LICENSE", "PROVENANCE.md"):
        shutil.copyfile(src / name, dst / name)
    lines = (src / "joints.csv").read_text().splitlines()
    (dst / "joints.csv").write_text("\n".join(lines[: 1 + FRAMES]) + "\n")
    for i in range(FRAMES):
        shutil.copyfile(src / "rgb" / f"{i:06d}.png", dst / "rgb" / f"{i:06d}.png")
    monkeypatch.setattr(real_data, "real_datasets", functools.partial(real_data.real_datasets, root=tmp_path / "real"))
    return dst


def test_evaluate_real_labels_the_real_photos_and_says_so(tmp_path, few_real_frames):
    out = tmp_path / "report"
    result = runner.invoke(app, ["evaluate", str(PANDA), "--real", "--out", str(out), "--no-silhouette",
                                 "--overlays", "2", "--timing-repeats", "1"])
    assert result.exit_code == 0, result.output
    m = json.loads((out / "metrics.json").read_text())
    assert m["images"] == FRAMES and "panda" in m["robots"]
    assert m["data_source"].startswith("real: real photos (ctrnet_panda)")
    assert 0.0 <= m["mask_iou"] <= 1.0
    assert m["own_mean_baseline"]["source"].startswith("test-set mean") and m["own_mean_baseline"]["images"] == FRAMES
    assert "the frames' own mean pose" in result.output
    # the joint readings of the fixed camera give the with-readings figures too
    assert m["pipeline"]["with_joint_readings_recording"]["across_recordings"]["recordings"] == 1
    assert "Data: real: real photos (ctrnet_panda)" in (out / "report.md").read_text()
    assert not Path(m["datasets"][0]).exists(), "the labelled real dataset is temporary"


@pytest.mark.parametrize("args, message", [([], "give at least one DATASET, or --real"),
                                            (["some_dataset", "--real"], "not both")])
def test_evaluate_needs_datasets_or_real_not_both(args, message, tmp_path):
    result = runner.invoke(app, ["evaluate", str(PANDA), *args, "--out", str(tmp_path / "r")])
    assert result.exit_code != 0
    assert message in result.output
    assert not (tmp_path / "r").exists()
