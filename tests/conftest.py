"""Shared fixtures: a small simulated session with known truth (made once per test run)."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("PYOPENGL_PLATFORM", "egl")


@pytest.fixture(scope="session")
def sim_ur5(tmp_path_factory) -> Path:
    """A 6-frame UR5 recording (session/, truth.json, calibration_true.json) with a person walking by."""
    from labeler.simulate.recorder import SimulateConfig, simulate_session

    out = tmp_path_factory.mktemp("sim") / "ur5"
    simulate_session(SimulateConfig("ur5", frames=6, seed=3, occluder_probability=1.0), out)
    return out


@pytest.fixture(scope="session")
def ur5_model():
    from labeler.kinematics import RobotModel
    from labeler.robots import robot_spec

    return RobotModel(robot_spec("ur5"))


def truth_T_camera_base(sim: Path) -> np.ndarray:
    return np.array(json.loads((sim / "truth.json").read_text())["T_camera_base"])
