"""`armsight simulate` through the CLI: a small run, and each bad input as one clean error line."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from tests.conftest import assert_choice_refused, assert_clean_failure

runner = CliRunner()


def run_sim(out: Path, *extra: str):
    return runner.invoke(app, ["simulate", "--out", str(out), "--workers", "1", *extra])


def test_simulate_writes_recordings_and_refuses_to_overwrite(tmp_path):
    out = tmp_path / "sim"
    result = run_sim(out, "--robot", "iiwa", "--frames", "2", "--recordings", "2", "--no-capture", "--seed", "4")
    assert result.exit_code == 0, result.output
    index = json.loads((out / "recordings.json").read_text())
    assert [r["path"] for r in index["recordings"]] == ["recording_000", "recording_001"]
    for r in index["recordings"]:
        truth = json.loads((out / r["path"] / "truth.json").read_text())
        assert truth["robot"] == "iiwa" and len(truth["frames"]) == 2 and len(truth["frames"][0]["q"]) == 7
        assert not (out / r["path"] / "calibration_capture").exists()
    assert_clean_failure(run_sim(out, "--frames", "2"), tmp_path / "absent")  # exists: refused
    assert (out / "recordings.json").is_file()  # and left alone


BAD = {
    "unknown robot": (["--robot", "ur7"], ["unknown robot 'ur7'", "valid: ur3"]),
    "zero frames": (["--frames", "0"], ["--frames must be a positive integer"]),
    "negative frames": (["--frames", "-3"], ["--frames must be a positive integer"]),
    "negative seed": (["--seed", "-1"], ["--seed must be a non-negative integer"]),
    "zero recordings": (["--recordings", "0"], ["--recordings must be a positive integer"]),
    "too few capture frames": (["--capture-frames", "2"], ["--capture-frames must be between 3 and 500"]),
    "probability": (["--occluder-probability", "1.5"], ["--occluder-probability must be within 0..1"]),
}


@pytest.mark.parametrize("name", list(BAD))
def test_bad_input_fails_cleanly(name, tmp_path):
    args, words = BAD[name]
    assert_clean_failure(run_sim(tmp_path / "sim", *args), tmp_path / "sim", *words)


def test_unknown_marker_is_refused_by_its_choices(tmp_path):
    """--marker is an Enum: typer refuses other values (exit 2, the choices named) before anything runs."""
    assert_choice_refused(run_sim(tmp_path / "sim", "--marker", "qr"), tmp_path / "sim", "qr", "aruco", "charuco")


def test_non_integer_option_is_one_line_through_the_entry_point(tmp_path):
    """Option types are checked by the CLI framework; the entry point still answers in one line."""
    out = tmp_path / "sim"
    proc = subprocess.run([sys.executable, "-m", "armsight.cli", "simulate", "--out", str(out), "--frames", "abc"],
                          capture_output=True, text=True, cwd=Path(__file__).parents[2], timeout=120)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error:") and "--frames" in lines[0], proc.stderr
    assert not out.exists()


def run_corpus(out: Path, *extra: str):
    return runner.invoke(app, ["simulate-corpus", "--out", str(out), "--workers", "0", *extra])


def test_simulate_corpus_writes_a_dataset_and_a_contact_sheet(tmp_path):
    import cv2

    out, sheet = tmp_path / "corpus", tmp_path / "sheet.png"
    result = run_corpus(out, "--family", "iiwa", "--placements", "2", "--frames", "2", "--camera", "realsense_d435",
                        "--contact-sheet", str(sheet))
    assert result.exit_code == 0, result.output
    meta = json.loads((out / "dataset.json").read_text())
    assert list(meta["robots"]) == ["iiwa"] and meta["count"] == 4
    assert {s["camera_model"] for s in meta["sessions"].values()} == {"realsense_d435"}
    img = cv2.imread(str(sheet))
    assert img is not None and img.shape[0] > 100
    assert_clean_failure(run_corpus(out, "--placements", "1"), tmp_path / "absent")  # exists: refused


CORPUS_BAD = {
    "family and robot": (["--family", "ur", "--robot", "ur5"], ["--family or --robot"]),
    "unknown robot": (["--robot", "ur7"], ["unknown robot 'ur7'"]),
    "zero placements": (["--placements", "0"], ["--placements and --frames must be positive"]),
}


@pytest.mark.parametrize("name", list(CORPUS_BAD))
def test_simulate_corpus_bad_input_fails_cleanly(name, tmp_path):
    args, words = CORPUS_BAD[name]
    assert_clean_failure(run_corpus(tmp_path / "c", *args), tmp_path / "c", *words)


def test_simulate_corpus_unknown_camera_is_refused_by_its_choices(tmp_path):
    assert_choice_refused(run_corpus(tmp_path / "c", "--camera", "gopro"), tmp_path / "c", "gopro", "kinect_v2",
                          "realsense_d435", "realsense_d455", "azure_kinect", "random")


def test_sigterm_stops_the_corpus_workers_and_leaves_nothing_behind(tmp_path):
    """``kill`` (SIGTERM) on a run with worker processes is taken as Ctrl-C: exit 130, one error line, the
    workers gone, no dataset and no temporary folder."""
    import signal
    import time

    import psutil

    out, log = tmp_path / "corpus", tmp_path / "stderr.txt"
    workers: list = []
    with log.open("w") as stderr:     # a file, not a pipe: workers left running would hold a pipe open
        proc = subprocess.Popen([sys.executable, "-m", "armsight.cli", "simulate-corpus", "--out", str(out),
                                 "--placements", "40", "--frames", "4", "--max-side", "160", "--workers", "2"],
                                stdout=subprocess.DEVNULL, stderr=stderr, text=True, cwd=Path(__file__).parents[2])
    try:
        deadline = time.monotonic() + 120
        while not any(p.is_file() for tmp in tmp_path.glob(".corpus.tmp*") for p in tmp.rglob("*.png")):
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
            time.sleep(0.2)
        workers = psutil.Process(proc.pid).children(recursive=True)
        assert workers
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=120)
        _, alive = psutil.wait_procs(workers, timeout=30)
    finally:
        for p in [proc, *workers]:
            try:
                p.kill()
            except (ProcessLookupError, psutil.NoSuchProcess):
                pass
    err = log.read_text()
    assert proc.returncode == 130, err
    lines = [line for line in err.strip().splitlines() if line.startswith("error:")]
    assert len(lines) == 1 and "interrupted" in lines[0], err
    assert "Traceback" not in err
    assert not alive
    assert not out.exists() and not list(tmp_path.glob(".corpus.tmp*"))
