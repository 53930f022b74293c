"""Data-parallel training with torch.distributed: under torchrun, or as local processes spawned here.

Several GPUs or machines (one process per GPU, NCCL), or CPU processes (gloo):

    torchrun --nproc_per_node=2 -m armsight.cli train DATASET --out RUN_DIR   # this machine
    torchrun --nnodes=2 --node_rank=R --master_addr=HOST --master_port=29500 \\
             --nproc_per_node=4 -m armsight.cli train DATASET --out RUN_DIR   # each of two machines

torchrun sets RANK, WORLD_SIZE and LOCAL_RANK; ``train`` then shares every global batch (``--batch-size``)
equally between the processes and only rank 0 writes RUN_DIR. ``armsight train --nproc N`` spawns N local
CPU processes on the gloo backend without torchrun (what the tests use).
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import torch
import torch.distributed as tdist

from armsight.labeler.errors import InputError

from .config import DistInfo, TrainConfig, TrainingInterrupted
from .loop import train


def dist_from_env() -> DistInfo | None:
    """This process's DistInfo when started by torchrun (WORLD_SIZE > 1), else None."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world <= 1:
        return None
    return DistInfo(int(os.environ["RANK"]), world, int(os.environ.get("LOCAL_RANK", "0")))


def backend_for(device: str) -> str:
    use_cuda = device.startswith("cuda") or (device == "auto" and torch.cuda.is_available())
    return "nccl" if use_cuda else "gloo"


def train_from_env(config: TrainConfig, **kwargs):
    """``train`` inside a torchrun process group (env:// rendezvous)."""
    info = dist_from_env()
    if info is None:
        return train(config, **kwargs)
    if backend_for(config.device) == "nccl":
        torch.cuda.set_device(info.local_rank)
    tdist.init_process_group(backend_for(config.device), init_method="env://")
    try:
        return train(config, dist=info, **kwargs)
    finally:
        tdist.destroy_process_group()


def _worker(rank: int, config: TrainConfig, world_size: int, init_file: str, threads: int, kwargs: dict) -> None:
    torch.set_num_threads(threads)
    tdist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank, world_size=world_size)
    try:
        train(config, dist=DistInfo(rank, world_size, rank), **kwargs)
    except TrainingInterrupted:
        pass
    finally:
        tdist.destroy_process_group()


def spawn_train(config: TrainConfig, nproc: int, threads: int | None = None, resume: bool = False,
                overwrite: bool = False) -> None:
    """Train with ``nproc`` local CPU processes (gloo); rank 0 writes ``config.out``.

    The run folder is checked here first, so bad input fails once, in this process.
    """
    from .loop import prepare_run_dir

    if config.device not in ("auto", "cpu"):
        raise InputError("$nproc spawns CPU processes; use torchrun for GPUs")
    config.device = "cpu"
    prepare_run_dir(Path(config.out), resume, overwrite)
    threads = threads or max(1, (os.cpu_count() or 1) // nproc)
    with tempfile.TemporaryDirectory(prefix="armsight-dist-") as tmp:
        torch.multiprocessing.spawn(_worker, args=(config, nproc, str(Path(tmp) / "store"), threads,
                                                   {"resume": resume, "overwrite": overwrite}),
                                    nprocs=nproc, join=True)
