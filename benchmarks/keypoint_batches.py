"""Shared by the keypoint-arch benchmarks: a run's model and a labelled dataset's batches at its input size."""

from __future__ import annotations

from pathlib import Path

import torch


def keypoint_batches(run: str | Path, dataset: str | Path, batch_size: int, what: str):
    """(model, DataLoader of un-augmented batches with keypoint targets); exits naming ``what`` when the run is
    not the keypoint arch."""
    from armsight.estimator.data.datasets import ArmDataset, collate, load_datasets
    from armsight.estimator.networks.checkpoint import load_run

    model, _ = load_run(run)
    cfg = model.config
    if getattr(model, "arch", "m18") != "keypoint":
        raise SystemExit(f"{run}: {what} is for keypoint-arch runs")
    data = load_datasets([dataset])
    ds = ArmDataset(data.items, cfg.robots, cfg.n_joints, (cfg.input_width, cfg.input_height), reach_m=cfg.reach_m)
    return model, torch.utils.data.DataLoader(ds, batch_size=batch_size, collate_fn=collate)


def run_dataset_args(doc: str):
    """Parsed ``RUN DATASET [--json FILE]`` of a keypoint benchmark (``doc``: its module docstring); torch on
    both cores."""
    import argparse

    parser = argparse.ArgumentParser(description=doc.splitlines()[0])
    parser.add_argument("run")
    parser.add_argument("dataset")
    parser.add_argument("--json", type=Path)
    torch.set_num_threads(2)
    return parser.parse_args()
