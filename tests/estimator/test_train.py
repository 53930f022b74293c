"""Training: it learns (fits its recording, and beats predicting the training mean on a recording it never saw),
resumes exactly, trains several robots at once, two gloo processes reach the single-process weights; validation holds
out whole
recordings, and the checkpoint keeps the split and the predict-the-training-mean baseline."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from armsight.estimator.data.baseline import FRAME_SPLIT, HELD_OUT, Baseline
from armsight.estimator.data.datasets import (
    ArmDataset,
    Augment,
    load_datasets,
    make_split,
    split_by_recording,
    split_indices,
)
from armsight.estimator.networks.checkpoint import load_checkpoint, load_run
from armsight.estimator.networks.device import resolve_device
from armsight.estimator.networks.m18 import MultiObjectiveNet
from armsight.estimator.training.config import TrainingInterrupted
from armsight.estimator.training.loop import resume_config, train
from armsight.labeler.errors import InputError

from .conftest import SIZE, small_config
from .synthetic import write_synthetic_dataset


def test_short_training_lowers_the_loss_and_fits_the_frames_of_its_recording(ur5_run, sim_ur5_dataset):
    # one recording: the split falls back to frames of that recording (not held-out), and says so. Its
    # validation frames sit between training frames of the same trajectory: beating the mean on them shows a
    # fit, not generalization (that is the held-out test below)
    assert ur5_run.meta["val_split"] == "frame" and ur5_run.meta["val_split_requested"] == "recording"
    assert ur5_run.meta["val_protocol"] == FRAME_SPLIT
    log = ur5_run.log
    assert log[-1]["train_total"] < 0.5 * log[0]["train_total"]
    assert log[-1]["val_total"] < 0.7 * log[0]["val_total"]

    model, meta = load_run(ur5_run.run_dir)
    assert not set(meta["train_ids"]) & set(meta["val_ids"]) and len(meta["val_ids"]) == 6   # 20 % of 30
    data = load_datasets([sim_ur5_dataset])
    by_id = {it.sample.id: it for it in data.items}
    train_joints = np.array([by_id[i].sample.joints_camera_m for i in meta["train_ids"]])
    val_items = [by_id[i] for i in meta["val_ids"]]
    val_joints = np.array([it.sample.joints_camera_m for it in val_items])
    baseline_m = np.linalg.norm(val_joints - train_joints.mean(0), axis=-1).mean()

    ds = ArmDataset(val_items, model.config.robots, model.config.n_joints, SIZE)
    with torch.no_grad():
        _, joints, _, _ = model(torch.stack([ds[i]["image"] for i in range(len(ds))]))
    error_m = np.linalg.norm(joints.numpy() - val_joints, axis=-1).mean()
    assert error_m < 0.7 * baseline_m, (error_m, baseline_m)


def test_training_beats_the_training_mean_on_a_held_out_recording(tmp_path):
    """Validation on a recording none of whose frames was trained on (4 recordings of 20 stick-figure frames,
    one held out). Measured (seeds 0/0, 0/3, 1/0 of data/training): joint error 0.69-0.74 of the training
    mean's, 0.50-0.57 across the image plane (a stick figure of constant line width says little about depth:
    there the model is no better than the mean), mask IoU 0.62-0.66 against 0.02-0.05."""
    ds = write_synthetic_dataset(tmp_path / "ds", {"ur5": 6}, 80, SIZE, seed=0, recordings=4)
    result = train(small_config(ds, tmp_path / "run", epochs=30, augment=False, val_fraction=0.25))
    meta = result.meta
    assert meta["val_protocol"] == HELD_OUT and len(meta["val_sessions"]) == 1
    assert not set(meta["val_sessions"]) & set(meta["train_sessions"])
    data = load_datasets([ds])
    by_id = {it.sample.id: it for it in data.items}
    val_items = [by_id[i] for i in meta["val_ids"]]
    assert len(val_items) == 20 and {it.session for it in val_items} == set(meta["val_sessions"])
    assert not {it.session for it in val_items} & {by_id[i].session for i in meta["train_ids"]}
    mean = np.mean([by_id[i].sample.joints_camera_m for i in meta["train_ids"]], axis=0)
    true = np.array([it.sample.joints_camera_m for it in val_items])
    model = result.model.eval()
    ds_val = ArmDataset(val_items, model.config.robots, model.config.n_joints, SIZE)
    with torch.no_grad():
        _, joints, _, _ = model(torch.stack([ds_val[i]["image"] for i in range(len(ds_val))]))
    pred = joints.numpy()

    def error(p, dims=slice(None)):
        return float(np.linalg.norm((p - true)[..., dims], axis=-1).mean())

    assert error(pred) < 0.85 * error(mean[None]), (error(pred), error(mean[None]))
    assert error(pred, slice(0, 2)) < 0.75 * error(mean[None], slice(0, 2))
    # the run's own held-out figures say the same: against the training-mean baseline on those frames
    assert result.log[-1]["val_mask_iou"] > meta["val_baseline"]["mask_iou"] + 0.4
    assert result.log[-1]["val_joint_error_median_cm"] < 0.85 * meta["val_baseline"]["joint_error_median_cm"]


def test_learning_rate_decays_from_1e_3_towards_1e_6(ur5_run):
    lrs = [row["lr"] for row in ur5_run.log]
    assert lrs[0] < 1e-3 and lrs[0] > 5e-4
    assert all(a > b for a, b in zip(lrs, lrs[1:]))
    assert lrs[-1] == pytest.approx(1e-6, rel=1e-3)


def test_checkpoint_holds_model_optimizer_scheduler_epoch_config_and_robots(ur5_run):
    run = ur5_run.run_dir
    state = load_checkpoint(run)
    assert {"model", "optimizer", "scheduler", "epoch", "config", "model_config", "meta"} <= set(state)
    assert state["epoch"] == 40 and state["finished"]
    assert state["meta"]["joint_names"]["ur5"][0] == "shoulder_pan_joint"
    assert state["config"]["input_width"] == SIZE[0]
    for name in ("log.csv", "loss_curves.png", "config.json"):
        assert (run / name).stat().st_size > 0
    assert len((run / "log.csv").read_text().splitlines()) == 41


def test_resume_after_interruption_gives_the_same_weights(synthetic_ur5, tmp_path):
    straight = train(small_config(synthetic_ur5, tmp_path / "straight", epochs=3))

    def interrupt(epoch, step):
        if (epoch, step) == (1, 2):
            raise KeyboardInterrupt

    with pytest.raises(TrainingInterrupted) as info:
        train(small_config(synthetic_ur5, tmp_path / "cut", epochs=3), on_step=interrupt)
    saved = load_checkpoint(info.value.checkpoint)
    assert (saved["epoch"], saved["step"]) == (1, 2)

    resumed = train(resume_config(tmp_path / "cut"), resume=True)
    for key in ("train_ids", "val_ids", "val_split", "train_sessions", "val_sessions"):
        assert resumed.meta[key] == straight.meta[key], key
    assert resumed.meta["baseline"]["joints_camera_m"] == straight.meta["baseline"]["joints_camera_m"]
    a, b = straight.model.state_dict(), resumed.model.state_dict()
    for k in a:
        assert torch.allclose(a[k], b[k], atol=1e-6), k
    assert [r["train_total"] for r in straight.log] == pytest.approx([r["train_total"] for r in resumed.log],
                                                                     rel=1e-6)


def test_resume_with_more_epochs_continues_the_longer_schedule(synthetic_ur5, tmp_path):
    # a finished run is at lr_final: a longer --epochs on resume must lift it to where a run planned that long is
    train(small_config(synthetic_ur5, tmp_path / "short", epochs=2, augment=False))
    extended = train(resume_config(tmp_path / "short", epochs=4), resume=True)
    planned = train(small_config(synthetic_ur5, tmp_path / "long", epochs=4, augment=False))
    lr_extended = [r["lr"] for r in extended.log]
    lr_planned = [r["lr"] for r in planned.log]
    assert lr_extended[1] == pytest.approx(1e-6)
    assert lr_extended[2:] == pytest.approx(lr_planned[2:], rel=1e-6)
    assert lr_extended[2] > 100 * lr_extended[1]


def test_resume_keeps_the_saved_split_whatever_the_options(synthetic_ur5, tmp_path):
    first = train(small_config(synthetic_ur5, tmp_path / "run", epochs=1))
    # another fraction and seed would draw another split: the resumed run keeps the checkpoint's samples
    resumed = train(resume_config(tmp_path / "run", epochs=2, val_fraction=0.5, seed=7), resume=True)
    assert resumed.meta["train_ids"] == first.meta["train_ids"]
    assert resumed.meta["val_ids"] == first.meta["val_ids"]


def test_one_model_trains_on_several_robots_with_padded_joints(synthetic_multi, tmp_path):
    result = train(small_config(synthetic_multi, tmp_path / "multi", epochs=1, augment=False))
    cfg = result.model.config
    assert cfg.robots == ["iiwa", "ur3", "ur5"] and cfg.n_joints == 7
    assert cfg.dof("ur3") == 6 and cfg.dof("iiwa") == 7
    # the 7th joint output gets no gradient from UR images: their padding row is masked out of the loss
    data = load_datasets([synthetic_multi])
    ds = ArmDataset(data.items, cfg.robots, 7, SIZE)
    ur = [i for i, it in enumerate(data.items) if it.sample.robot != "iiwa"][:4]
    batch = {k: torch.stack([ds[i][k] for i in ur]) for k in ds[0]}
    assert batch["joint_valid"][:, 6].sum() == 0
    from armsight.estimator.networks.losses import multi_objective_loss

    model = result.model.train()
    model.zero_grad()
    multi_objective_loss(model(batch["image"]), batch)["total"].backward()
    bias_grad = model.joints_fc[2].bias.grad.view(7, 3)
    assert torch.all(bias_grad[6] == 0) and torch.any(bias_grad[:6] != 0)


def test_split_is_seeded_80_20_and_disjoint():
    train_idx, val_idx = split_indices(40, 0.2, seed=0)
    assert len(val_idx) == 8 and len(train_idx) == 32 and not set(train_idx) & set(val_idx)
    assert split_indices(40, 0.2, seed=0) == (train_idx, val_idx)
    assert split_indices(40, 0.2, seed=1)[1] != val_idx


def test_split_by_recording_keeps_every_recording_on_one_side_and_is_seeded():
    rng = np.random.default_rng(0)
    recordings = [f"rec{k}" for k in rng.integers(0, 10, 300)]          # 10 recordings, uneven frame counts
    train_idx, val_idx = split_by_recording(recordings, 0.2, seed=0)
    train_recs, val_recs = {recordings[i] for i in train_idx}, {recordings[i] for i in val_idx}
    assert len(val_recs) == 2 and len(train_recs) == 8 and not train_recs & val_recs
    assert sorted(train_idx + val_idx) == list(range(300))
    assert split_by_recording(recordings, 0.2, seed=0) == (train_idx, val_idx)
    assert any({recordings[i] for i in split_by_recording(recordings, 0.2, seed=s)[1]} != val_recs
               for s in range(1, 6))
    assert len({recordings[i] for i in split_by_recording(recordings[:20] + ["other"], 0.01, 0)[1]}) == 1  # >= 1
    assert split_by_recording(["a"] * 5, 0.2, 0) == (list(range(5)), [])


def test_split_falls_back_to_frames_with_one_recording_and_names_it(synthetic_ur5, tmp_path):
    data = load_datasets([synthetic_ur5])                 # one recording
    split = make_split(data, "recording", 0.2, 0)
    assert split.val_split == "frame" and len(split.val) == 4 and "not held-out" in split.warning
    assert split.protocol == FRAME_SPLIT
    frame = make_split(data, "frame", 0.2, 0)
    assert frame.warning is None and (frame.train, frame.val) == split_indices(20, 0.2, 0)
    with pytest.raises(InputError, match="recording, frame"):
        make_split(data, "session", 0.2, 0)
    multi = load_datasets([write_synthetic_dataset(tmp_path / "m", {"ur5": 6}, 12, SIZE, recordings=4)])
    split = make_split(multi, "recording", 0.25, 0)
    assert split.protocol == HELD_OUT and split.warning is None
    assert len({multi.recordings[i] for i in split.val}) == 1


def test_run_saves_its_recordings_and_the_training_mean_baseline(tmp_path):
    ds = write_synthetic_dataset(tmp_path / "ds", {"ur5": 6, "ur3": 6}, 10, SIZE, seed=4, recordings=5)
    warnings = []
    result = train(small_config(ds, tmp_path / "run", epochs=1, augment=False), warn=warnings.append)
    assert warnings == []
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=True)
    meta = state["meta"]
    assert meta["val_split"] == "recording" and meta["val_protocol"] == HELD_OUT
    assert len(meta["val_sessions"]) == 2 and len(meta["train_sessions"]) == 8      # round(0.2 x 10)
    assert not set(meta["val_sessions"]) & set(meta["train_sessions"])
    data = load_datasets([ds])
    by_id = {it.sample.id: it for it in data.items}
    assert {by_id[i].session for i in meta["val_ids"]} == set(meta["val_sessions"])
    # the baseline: means of the training samples only, per robot; the mean mask at the input size
    baseline = Baseline.from_state(meta["baseline"])
    assert baseline.source == "training mean"
    for robot in ("ur3", "ur5"):
        rows = [by_id[i].sample for i in meta["train_ids"] if by_id[i].sample.robot == robot]
        assert baseline.joints_camera_m[robot] == pytest.approx(np.mean([s.joints_camera_m for s in rows], 0))
        assert baseline.samples[robot] == len(rows)
    assert meta["baseline"]["mask_mean"]["ur5"].dtype == torch.float16
    assert tuple(meta["baseline"]["mask_mean"]["ur5"].shape) == (SIZE[1], SIZE[0])
    assert "joint_error_median_cm" in meta["val_baseline"] and "val_mask_iou" in result.log[-1]
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["train"]["val_split"] == "recording"
    assert saved["meta"]["val_sessions"] == meta["val_sessions"]
    assert saved["meta"]["baseline"]["source"] == "training mean"
    # the paper's protocol on request: frames of the same recordings on both sides
    frame = train(small_config(ds, tmp_path / "frame", epochs=1, augment=False, val_split="frame"))
    assert frame.meta["val_split"] == "frame" and frame.meta["val_protocol"] == FRAME_SPLIT
    assert set(frame.meta["val_sessions"]) <= set(frame.meta["train_sessions"])


def test_augmentation_changes_pixels_only_and_is_seeded(synthetic_ur5):
    data = load_datasets([synthetic_ur5])
    plain = ArmDataset(data.items, ["ur5"], 6, SIZE)
    aug = ArmDataset(data.items, ["ur5"], 6, SIZE, Augment(), seed=3)
    a, p = aug[5], plain[5]
    for k in ("mask", "joints", "joint_valid", "base", "type"):
        assert torch.equal(a[k], p[k]), k
    assert not torch.equal(a["image"], p["image"])
    assert float((a["image"] - p["image"]).abs().mean()) < 0.15      # light: the robot is still there
    assert torch.equal(aug[5]["image"], a["image"])                  # same seed, epoch, index: same draw
    aug.set_epoch(1)
    assert not torch.equal(aug[5]["image"], a["image"])


def test_device_auto_picks_cuda_when_present(monkeypatch):
    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    assert resolve_device("auto") == torch.device("cuda:0")
    assert resolve_device("auto", local_rank=1) == torch.device("cuda:1")
    monkeypatch.setattr(torch.cuda, "is_available", lambda: False)
    assert resolve_device("auto") == torch.device("cpu")
    with pytest.raises(InputError, match="no CUDA"):
        resolve_device("cuda")


def test_two_gloo_processes_match_one_process(synthetic_ur5, tmp_path):
    from armsight.estimator.training.distributed import spawn_train

    # 16 training images, global batch 8: two steps; each process takes 4 images of every batch
    one = train(small_config(synthetic_ur5, tmp_path / "one", epochs=1, batch_size=8))
    spawn_train(small_config(synthetic_ur5, tmp_path / "two", epochs=1, batch_size=8), nproc=2, threads=1)
    model, _ = load_run(tmp_path / "two")
    a, b = one.model.state_dict(), model.state_dict()
    torch.manual_seed(0)
    initial = MultiObjectiveNet(model.config).state_dict()
    assert float((a["conv1.0.weight"] - initial["conv1.0.weight"]).abs().max()) > 1e-4   # training moved it
    # float sums differ in order; Adam's first steps (about lr * sign(gradient)) amplify that only for
    # the odd weight whose gradient is ~0, so: every weight within a tenth of a step, nearly all within 1e-6
    diffs = torch.cat([(a[k] - b[k]).abs().flatten() for k in a])
    assert float(diffs.max()) < 1e-4
    assert float((diffs > 1e-6).float().mean()) < 1e-3
    log_two = load_checkpoint(tmp_path / "two")["log"]
    assert log_two[0]["train_total"] == pytest.approx(one.log[0]["train_total"], rel=1e-4)
