"""Estimator fixtures, made once per test run: a simulated + labelled UR5 dataset with a model trained on
it, and tiny array-made datasets for tests that only need tensors."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from .synthetic import write_synthetic_dataset

SIZE = (64, 53)          # tiny input size: every test trains in seconds on two cores


@pytest.fixture(autouse=True)
def estimator_threads(one_torch_thread):
    """Every estimator test on one torch thread (tests/conftest.py)."""
    yield


@pytest.fixture(scope="session")
def sim_ur5_dataset(tmp_path_factory) -> Path:
    """30 simulated UR5 frames (one recording, one camera), labelled with the true calibration."""
    from armsight.labeler.labelling import LabelConfig, label_sessions
    from armsight.labeler.simulate.recorder import SimulateConfig, simulate_session

    root = tmp_path_factory.mktemp("est_sim")
    simulate_session(SimulateConfig(robot="ur5", frames=30, seed=1), root / "ur5")
    T = np.array(json.loads((root / "ur5" / "truth.json").read_text())["T_camera_base"])
    label_sessions([root / "ur5" / "session"], [T], root / "ur5_dataset", LabelConfig(workers=1))
    return root / "ur5_dataset"


@pytest.fixture(scope="session")
def ur5_run(sim_ur5_dataset, tmp_path_factory):
    """The paper's network (m18) trained on the simulated UR5 frames (40 epochs of 6 steps at 64x53, seeded
    80/20 split)."""
    from armsight.estimator.training.config import TrainConfig
    from armsight.estimator.training.loop import train

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("est_runs") / "ur5_run"
    return train(TrainConfig([str(sim_ur5_dataset)], str(out), arch="m18", input_width=SIZE[0],
                             input_height=SIZE[1], epochs=40, batch_size=4, seed=0))


@pytest.fixture(scope="session")
def ur5_keypoint_run(sim_ur5_dataset, tmp_path_factory):
    """The keypoint network (the default arch) trained on the simulated UR5 frames at 96x80."""
    from armsight.estimator.training.config import TrainConfig
    from armsight.estimator.training.loop import train

    torch.set_num_threads(1)
    out = tmp_path_factory.mktemp("est_runs") / "ur5_keypoint_run"
    return train(TrainConfig([str(sim_ur5_dataset)], str(out), input_width=96, input_height=80, epochs=30,
                             batch_size=4, seed=0))


@pytest.fixture(scope="session")
def synthetic_ur5(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("est_syn") / "ur5", {"ur5": 6}, 20, SIZE, seed=0)


@pytest.fixture(scope="session")
def synthetic_iiwa(tmp_path_factory) -> Path:
    return write_synthetic_dataset(tmp_path_factory.mktemp("est_syn") / "iiwa", {"iiwa": 7}, 16, SIZE, seed=1)


@pytest.fixture(scope="session")
def synthetic_multi(tmp_path_factory) -> Path:
    """UR3 + UR5 (6 joints) and iiwa (7 joints) in one dataset."""
    return write_synthetic_dataset(tmp_path_factory.mktemp("est_syn") / "multi", {"ur3": 6, "ur5": 6, "iiwa": 7},
                                   6, SIZE, seed=2)


def small_config(dataset: Path, out: Path, **kw):
    """A tiny m18 run (pass arch="keypoint" for the keypoint network)."""
    from armsight.estimator.training.config import TrainConfig

    base = dict(arch="m18", input_width=SIZE[0], input_height=SIZE[1], epochs=2, batch_size=4, seed=0)
    base.update(kw)
    return TrainConfig([str(dataset)], str(out), **base)
