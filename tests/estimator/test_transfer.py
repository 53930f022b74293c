"""Transfer: exactly the named layers stay frozen, 6 joints become 7, the type classes grow, and the
feature cache trains the heads exactly as the full network would."""

from __future__ import annotations

import pytest
import torch

from armsight.estimator.data.datasets import ArmDataset, collate, load_datasets
from armsight.estimator.networks.checkpoint import load_run
from armsight.estimator.networks.losses import multi_objective_loss
from armsight.estimator.training.loop import train
from armsight.estimator.training.transfer import (
    FeatureCache,
    freeze_for_transfer,
    is_trainable_in_transfer,
    transfer_model,
)
from armsight.labeler.errors import InputError

from .conftest import SIZE, small_config

TRAINABLE_LAYERS = {"mask_conv3", "mask_conv4", "joints_fc", "base_fc", "type_fc"}


def iiwa_joints():
    return {"iiwa": [f"iiwa_joint_{i}" for i in range(7)]}


def test_transfer_turns_the_6_joint_model_into_a_7_joint_one_copying_parameters(ur5_run):
    base, _ = load_run(ur5_run.run_dir)
    model = transfer_model(base, iiwa_joints())
    assert model.config.robots == ["ur5", "iiwa"] and model.config.n_joints == 7
    assert model.joints_fc[2].out_features == 21 and model.type_fc[2].out_features == 2
    new, old = model.state_dict(), base.state_dict()
    for k, v in old.items():
        if k.startswith(("joints_fc.2.", "type_fc.2.")):
            assert torch.equal(new[k][: len(v)], v), k          # the base robot's rows are copied
        else:
            assert torch.equal(new[k], v), k
    trainable = freeze_for_transfer(model)
    assert {name.split(".")[0] for name in trainable} == TRAINABLE_LAYERS
    frozen = [m for n, m in model.named_modules() if isinstance(m, torch.nn.Conv2d)
              and not n.startswith(("mask_conv3", "mask_conv4"))]
    assert len(frozen) == 9           # trunk (6), first two of the mask branch, regression convolution
    assert not any(p.requires_grad for m in frozen for p in m.parameters())


def test_transfer_training_leaves_frozen_parameters_unchanged(ur5_run, synthetic_iiwa, tmp_path):
    base, _ = load_run(ur5_run.run_dir)
    result = train(small_config(synthetic_iiwa, tmp_path / "transfer", epochs=2, base_run=str(ur5_run.run_dir),
                                transfer=True))
    model, meta = load_run(result.run_dir)
    assert meta["robots"] == ["ur5", "iiwa"] and meta["joint_names"]["iiwa"][6] == "iiwa_joint_6"
    assert model.config.n_joints == 7 and meta["transfer"]
    new, old = model.state_dict(), base.state_dict()
    changed = set()
    for k, v in old.items():
        grown = k.startswith(("joints_fc.2.", "type_fc.2."))   # compare the base model's rows
        same = torch.equal(new[k][: len(v)], v) if grown else torch.equal(new[k], v)
        if not is_trainable_in_transfer(k):
            assert same, f"frozen {k} changed"
        elif not same:
            changed.add(k.split(".")[0])
    assert changed == TRAINABLE_LAYERS
    assert result.log[-1]["train_total"] < result.log[0]["train_total"]


def test_transfer_needs_the_flag_when_joint_counts_differ(ur5_run, synthetic_iiwa, tmp_path):
    with pytest.raises(InputError, match=r"iiwa.*7 joints.*use transfer"):
        train(small_config(synthetic_iiwa, tmp_path / "no_flag", base_run=str(ur5_run.run_dir)))
    assert not (tmp_path / "no_flag").exists()


def _transfer_setup(ur5_run, synthetic_iiwa):
    base, _ = load_run(ur5_run.run_dir)
    model = transfer_model(base, iiwa_joints())
    freeze_for_transfer(model)
    data = load_datasets([synthetic_iiwa])
    ds = ArmDataset(data.items, model.config.robots, 7, SIZE)
    return model, ds


def test_cached_and_uncached_transfer_give_the_same_gradients(ur5_run, synthetic_iiwa, tmp_path):
    model, ds = _transfer_setup(ur5_run, synthetic_iiwa)
    idx = [3, 0, 7, 5]
    batch = collate([ds[i] for i in idx])
    model.train()
    model.zero_grad()
    multi_objective_loss(model(batch["image"]), batch)["total"].backward()
    full = {n: p.grad.clone() for n, p in model.named_parameters() if p.requires_grad}
    assert all(p.grad is None for p in model.parameters() if not p.requires_grad)

    for budget_mb in (1024.0, 0.0):                     # in memory, and on disk
        cache = FeatureCache(model, ds, torch.device("cpu"), budget_mb, tmp_path / f"cache{budget_mb}")
        assert cache.on_disk == (budget_mb == 0.0)
        features, targets = cache.batch(idx)
        model.zero_grad()
        multi_objective_loss(model.heads(*features), targets)["total"].backward()
        for n, g in full.items():
            assert torch.allclose(model.get_parameter(n).grad, g, atol=1e-6, rtol=1e-4), n
        cache.close()
    assert not (tmp_path / "cache0.0").exists()


def test_cached_and_uncached_transfer_runs_reach_the_same_weights(ur5_run, synthetic_iiwa, tmp_path):
    runs = [train(small_config(synthetic_iiwa, tmp_path / f"cache_{c}", epochs=1, base_run=str(ur5_run.run_dir),
                               transfer=True, augment=False, feature_cache=c)) for c in (True, False)]
    a, b = (r.model.state_dict() for r in runs)
    diffs = torch.cat([(a[k] - b[k]).abs().flatten() for k in a])
    assert float(diffs.max()) < 1e-4 and float((diffs > 1e-6).float().mean()) < 1e-3
    assert any("feature cache" in n for n in runs[0].notes)


# ---------------------------------------------------------------- data-parallel transfer: the cache folders

RANK0_MKDIR_DELAY_S = 8.0   # how long rank 0 holds back its mkdir of RUN_DIR while another rank may run ahead


def _cache_race_worker(rank: int, config, init_file: str, seen: str) -> None:
    """One of two gloo ranks of a cached transfer run. Rank 0 is made slow to create RUN_DIR (it waits until
    something else has made it, or RANK0_MKDIR_DELAY_S): without a barrier between rank 0's mkdir and the other
    ranks' cache folders, rank 1 creates RUN_DIR/.feature_cache-1 first and rank 0's mkdir fails with
    FileExistsError. Every rank also checks, after each step, that its memory-mapped cache is in RUN_DIR."""
    import os
    import pathlib
    import time

    import torch.distributed as tdist

    from armsight.estimator.training.config import DistInfo

    torch.set_num_threads(1)
    run = pathlib.Path(config.out)
    if rank == 0:
        real_mkdir = pathlib.Path.mkdir

        def late_mkdir(self, *args, **kwargs):
            if self == run:
                t0 = time.monotonic()
                while not run.exists() and time.monotonic() - t0 < RANK0_MKDIR_DELAY_S:
                    time.sleep(0.05)
            return real_mkdir(self, *args, **kwargs)

        pathlib.Path.mkdir = late_mkdir

    def check_cache(epoch, step):
        files = sorted(p.name for p in (run / f".feature_cache-{rank}").glob("features_*.npy"))
        assert files == ["features_0.npy", "features_1.npy"], (rank, files, sorted(os.listdir(run.parent)))
        pathlib.Path(seen, f"rank{rank}-step{step}").touch()

    tdist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=2)
    try:
        train(config, dist=DistInfo(rank, 2, rank), on_step=check_cache)
    finally:
        tdist.destroy_process_group()


def test_two_gloo_processes_each_build_their_disk_cache_inside_the_new_run(synthetic_ur5, synthetic_iiwa, tmp_path):
    base = train(small_config(synthetic_ur5, tmp_path / "base", epochs=1, augment=False)).run_dir
    out = tmp_path / "transfer"
    config = small_config(synthetic_iiwa, out, epochs=1, batch_size=8, base_run=str(base), transfer=True,
                          augment=False, cache_mb=0.0, device="cpu")   # cache_mb=0: the caches go to disk
    seen = tmp_path / "seen"
    seen.mkdir()
    torch.multiprocessing.spawn(_cache_race_worker, args=(config, str(tmp_path / "store"), str(seen)), nprocs=2,
                                join=True)
    # 13 training images (16 less a 20 % split), batches of 8: one step, 4 images per rank
    assert sorted(p.name for p in seen.iterdir()) == ["rank0-step1", "rank1-step1"]
    model, meta = load_run(out)
    assert meta["transfer"] and meta["feature_cache"]["on_disk"] and model.config.robots == ["ur5", "iiwa"]
    assert not list(out.glob(".feature_cache-*"))                       # each rank removed its own
    assert not [p.name for p in tmp_path.iterdir() if p.name.startswith(".")]   # no run folder set aside
