"""The Ray engine of simulate-corpus and label on a local Ray cluster (``ray.init(num_cpus=2)`` here): the same
bytes as the local engine, a worker killed mid-run rerun by Ray, an interrupted run resumed, a cluster that
cannot be reached refused in one line.

The cluster is made once for the module and its two workers keep their renderers from test to test (each
builds one with its first task), so the tests share it in the order below."""

from __future__ import annotations

import logging
import os
import signal
import sys
import time
from pathlib import Path

import psutil
import pytest
import ray
from typer.testing import CliRunner

from armsight.cli.main import app, main
from armsight.labeler.dataset import partial_folder
from armsight.labeler.engine import EngineConfig, EngineError
from armsight.labeler.labelling import LabelConfig, label_sessions
from armsight.labeler.simulate.corpus import CorpusConfig, make_corpus
from tests.conftest import truth_T_camera_base

RAY = EngineConfig("ray")
CORPUS = CorpusConfig(placements=4, frames=1, seed=4, max_side_px=128, workers=0)
runner = CliRunner()


@pytest.fixture(scope="module")
def cluster():
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, logging_level=logging.ERROR,
             object_store_memory=100 * 2**20)
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def session(tmp_path_factory) -> Path:
    """A small simulated recording (4 frames of 320x240, people walking by, no calibration capture)."""
    from armsight.labeler.camera import CameraIntrinsics
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    out = tmp_path_factory.mktemp("sim") / "ur5"
    simulate_session(SimulateConfig("ur5", frames=4, seed=3, capture=False, occluder_probability=1.0, workers=0,
                                    camera=CameraIntrinsics(320, 240, 260.0, 260.0, 159.5, 119.5)), out)
    return out


@pytest.fixture(scope="module")
def local_corpus(tmp_path_factory) -> Path:
    """CORPUS made by the local engine (in this process)."""
    out = tmp_path_factory.mktemp("local") / "corpus"
    make_corpus(CORPUS, out)
    return out


def files(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def assert_same_dataset(a: Path, b: Path) -> None:
    fa, fb = files(a), files(b)
    assert sorted(fa) == sorted(fb)
    assert [k for k in fa if fa[k] != fb[k]] == []
    assert any(k.endswith(".png") for k in fa) and "samples.jsonl" in fa


def busy_workers() -> list[psutil.Process]:
    """This process's Ray workers that are running a task now."""
    found = []
    for p in psutil.Process().children(recursive=True):
        try:
            if (p.cmdline() or [""])[0].startswith("ray::_run_task"):
                found.append(p)
        except psutil.Error:
            pass
    return found


def test_an_unreachable_cluster_is_one_line_and_writes_nothing(tmp_path):
    out = tmp_path / "corpus"
    t0 = time.monotonic()
    with pytest.raises(EngineError) as info:
        make_corpus(CORPUS, out, engine=EngineConfig("ray", address="127.0.0.1:1"))
    assert time.monotonic() - t0 < 10
    assert str(info.value).startswith("cannot reach the Ray cluster at 127.0.0.1:1: ") and "\n" not in str(info.value)
    assert list(tmp_path.iterdir()) == []
    with pytest.raises(EngineError, match="auto or HOST:PORT"):
        make_corpus(CORPUS, out, engine=EngineConfig("ray", address="headnode"))
    with pytest.raises(ValueError, match="needs the ray engine"):
        make_corpus(CORPUS, out, engine=EngineConfig("local", address="auto"))


@pytest.mark.parametrize("command", ["simulate-corpus", "label"])
def test_the_cli_says_so_in_one_line_through_the_entry_point(command, session, monkeypatch, capsys, tmp_path):
    out = tmp_path / "out"
    args = ["--out", str(out), "--engine", "ray", "--address", "127.0.0.1:1"]
    if command == "label":
        args = [str(session / "session"), "--calibration", str(session / "calibration_true.json"), *args]
    monkeypatch.setattr(sys, "argv", ["armsight", command, *args])
    with pytest.raises(SystemExit) as exit_info:
        main()
    err = capsys.readouterr().err.strip().splitlines()
    assert exit_info.value.code == 2, err
    assert len(err) == 1 and err[0].startswith("error: cannot reach the Ray cluster at 127.0.0.1:1: "), err
    assert list(tmp_path.iterdir()) == []


def test_address_needs_the_ray_engine(tmp_path):
    result = runner.invoke(app, ["simulate-corpus", "--out", str(tmp_path / "c"), "--address", "auto"])
    assert result.exit_code == 2 and "--address needs --engine ray" in result.output
    assert not (tmp_path / "c").exists()


def test_a_killed_worker_is_rerun_and_the_corpus_is_complete_and_identical(cluster, local_corpus, tmp_path):
    """SIGKILL a busy worker once half the placements are in: Ray reruns its task on another worker, whose
    attempt finds nothing half-written; the dataset is the local engine's, byte for byte."""
    out = tmp_path / "corpus"
    killed = []
    kill_one = _kill_a_busy_worker_once(partial_folder(out) / ".parts", killed, after=CORPUS.placements // 2)
    summary = make_corpus(CORPUS, out, progress=kill_one, engine=RAY)
    assert killed and not psutil.pid_exists(killed[0])
    assert summary["retried"] >= 1 and summary["resumed"] == 0 and summary["engine"] == "ray"
    assert summary["frames"] == CORPUS.placements
    assert_same_dataset(local_corpus, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["corpus"]      # no partial folder left


def _kill_a_busy_worker_once(parts: Path, killed: list, after: int):
    """A progress callback that SIGKILLs one Ray worker busy with an attempt, once ``after`` items are done."""

    def kill_one(done, total):
        if killed or done < after:
            return
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            busy = busy_workers()
            started = [p for p in parts.iterdir() if ".tmp-" in p.name]   # attempts in flight
            if busy and len(started) >= len(busy):
                busy[0].send_signal(signal.SIGKILL)
                killed.append(busy[0].pid)
                return
            time.sleep(0.01)
        raise AssertionError("no busy worker to kill")

    return kill_one


def test_the_cli_runs_both_commands_on_ray(cluster, session, tmp_path, monkeypatch):
    from armsight.labeler.engine import RayCluster

    ran = []
    real_map = RayCluster.map
    monkeypatch.setattr(RayCluster, "map", lambda self, fn, jobs: ran.append(len(jobs)) or real_map(self, fn, jobs))
    out = tmp_path / "corpus"
    result = runner.invoke(app, ["simulate-corpus", "--out", str(out), "--engine", "ray", "--placements", "1",
                                 "--frames", "2", "--max-side", "128"])
    assert result.exit_code == 0, result.output
    assert "wrote" in result.output and (out / "samples.jsonl").read_text().count("\n") == 2
    ds = tmp_path / "labels"
    result = runner.invoke(app, ["label", str(session / "session"), "--calibration",
                                 str(session / "calibration_true.json"), "--out", str(ds), "--engine", "ray"])
    assert result.exit_code == 0, result.output
    assert "labelled 4 frames" in result.output and any(line.startswith("labelling: 4/4, ")
                                                        for line in result.output.splitlines())
    assert ran == [1, 1]          # one placement, one chunk of up to 16 frames: on Ray


def test_labels_on_ray_are_the_local_engine_s(cluster, session, tmp_path):
    config = LabelConfig(workers=1, chunk_frames=1)
    T = [truth_T_camera_base(session)]
    local = label_sessions([session / "session"], T, tmp_path / "local", config)
    remote = label_sessions([session / "session"], T, tmp_path / "ray", config, engine=RAY)
    assert local.frames == remote.frames == 4 and remote.retried == 0 and remote.resumed == 0
    assert_same_dataset(tmp_path / "local", tmp_path / "ray")


def test_an_interrupted_run_keeps_its_parts_and_the_next_one_skips_them(cluster, local_corpus, tmp_path):
    """Ctrl-C with one placement to go (its task dropped, its worker stopped): the finished ones are kept
    and the next run makes only the one that is missing."""
    out = tmp_path / "corpus"

    def interrupt(done, total):
        if done == total - 1:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        make_corpus(CORPUS, out, progress=interrupt, engine=RAY)
    kept = [p for p in (partial_folder(out) / ".parts").iterdir() if not p.name.startswith(".")]
    assert len(kept) == CORPUS.placements - 1 and not out.exists()
    summary = make_corpus(CORPUS, out, engine=RAY)
    assert summary["resumed"] == len(kept) and summary["frames"] == CORPUS.placements
    assert_same_dataset(local_corpus, out)
    # another corpus (another seed) into the same place starts afresh
    other = make_corpus(CorpusConfig(**{**CORPUS.__dict__, "seed": 5, "placements": 1}), out, overwrite=True,
                        engine=RAY)
    assert other["resumed"] == 0 and other["frames"] == 1


def test_a_worker_killed_while_labelling_is_rerun_and_the_labels_are_the_local_engine_s(cluster, tmp_path):
    """A recording of 24 frames in chunks of 2, one busy worker SIGKILLed once the first chunk is in: its chunk
    is rerun, nothing half-written is read, and the dataset is the local engine's byte for byte."""
    from armsight.labeler.camera import CameraIntrinsics
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    sim = tmp_path / "sim"
    simulate_session(SimulateConfig("ur5", frames=24, seed=5, capture=False, workers=0,
                                    camera=CameraIntrinsics(320, 240, 260.0, 260.0, 159.5, 119.5)), sim)
    config, T = LabelConfig(workers=1, chunk_frames=2), [truth_T_camera_base(sim)]
    label_sessions([sim / "session"], T, tmp_path / "local", config)
    out, killed = tmp_path / "ray", []
    kill_one = _kill_a_busy_worker_once(partial_folder(out) / ".parts", killed, after=1)
    stats = label_sessions([sim / "session"], T, out, config, engine=RAY, progress=kill_one)
    assert killed and not psutil.pid_exists(killed[0])
    assert stats.frames == 24 and stats.retried >= 1 and stats.resumed == 0
    assert_same_dataset(tmp_path / "local", out)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["local", "ray", "sim"]   # no partial folder left
