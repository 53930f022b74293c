"""Shared fixtures: a small simulated session with known truth (made once per test run)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")
# under pytest-xdist (``make test`` runs TEST_WORKERS=2 processes) each gets one torch/OpenMP thread: two
# workers of two threads each on two cores run several times slower than two of one
if "PYTEST_XDIST_WORKER" in os.environ:
    for _var in ("OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(_var, "1")


@pytest.fixture
def one_torch_thread():
    """Deterministic, and fair to the other processes on a shared 2-core machine (two torch threads there are
    several times slower when another job runs)."""
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


@pytest.fixture(scope="session")
def sim_ur5(tmp_path_factory) -> Path:
    """A 6-frame UR5 recording (session/, calibration_capture/ of 16 ArUco poses, truth/, truth.json,
    calibration_true.json) with people walking by and a second robot."""
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    out = tmp_path_factory.mktemp("sim") / "ur5"
    simulate_session(SimulateConfig("ur5", frames=6, seed=3, occluder_probability=1.0,
                                    second_robot_probability=1.0, capture_frames=16), out)
    return out


@pytest.fixture(scope="session")
def ur5_model():
    from armsight.labeler.kinematics import RobotModel
    from armsight.labeler.robots import robot_spec

    return RobotModel(robot_spec("ur5"))


def truth_T_camera_base(sim: Path) -> np.ndarray:
    return np.array(json.loads((sim / "truth.json").read_text())["T_camera_base"])


def assert_clean_failure(result, out: Path, *words: str) -> str:
    """A CLI run failed as bad input should: exit 2, one ``error:`` line holding ``words``, no traceback,
    no output and no temporary folder left behind. Returns the error line."""
    assert result.exit_code == 2, result.output
    lines = [line for line in result.output.strip().splitlines() if line.startswith("error:")]
    assert len(lines) == 1, result.output
    assert "Traceback" not in result.output
    for w in words:
        assert w in lines[0], lines[0]
    assert not out.exists()
    assert not [p for p in out.parent.iterdir() if p.name.startswith(f".{out.name}.tmp")]
    return lines[0]


def assert_choice_refused(result, out: Path | None, value: str, *choices: str) -> None:
    """typer refused a value outside an Enum option's choices: exit 2, the value and every choice named in its
    error box, no traceback, nothing written at ``out``."""
    assert result.exit_code == 2, result.output
    text = " ".join(result.output.replace("│", " ").split())     # the box wraps the message; join it back
    assert f"'{value}' is not one of " + ", ".join(f"'{c}'" for c in choices) in text, text
    assert "Traceback" not in result.output
    assert out is None or not out.exists()
