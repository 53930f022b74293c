"""A job's outputs in parts, one per task, each whole or absent (what lets an engine rerun or skip a task).

A task writes its files into a fresh folder of its own beside the finished parts; when it is done its result
is stored there and the folder renamed to the part's name in one step. A task that dies leaves only its
fresh folder (``.<name>.tmp-*``), which no later step reads; a part already there is not made again (a rerun
of the task or of the whole job gets its stored result back). When every part is there, ``merge_parts``
moves their files into the dataset folder, at the same relative paths.

The stored result is a pickle: an internal file of the job's own temporary folder, read back only by runs of
the same job (the same code and inputs).
"""

from __future__ import annotations

import hashlib
import json
import os
import pickle
import shutil
import socket
import tempfile
from pathlib import Path
from typing import Callable, TypeVar

from .errors import InputError

R = TypeVar("R")
RESULT = ".result.pkl"


def fingerprint(description: object) -> str:
    """A short hash of a JSON-able description of a job (what its parts depend on)."""
    text = json.dumps(description, sort_keys=True, default=str, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:32]


def stored_result(parts: str | Path, name: str):
    """The result of part ``name`` of ``parts`` if it is there, else None."""
    path = Path(parts) / name / RESULT
    if not path.is_file():
        return None
    with open(path, "rb") as fh:
        return pickle.load(fh)


def make_part(parts: str | Path, name: str, make: Callable[[Path], R],
              complete: Callable[[R], bool] = lambda result: True) -> R:
    """Part ``name`` of ``parts``: ``make(folder)`` writes its files into a fresh folder and returns its result;
    a ``complete`` result is stored and the folder renamed to ``parts/name``, else the folder is removed. A part
    already there is not made again: its stored result is returned."""
    parts = Path(parts)
    done = stored_result(parts, name)
    if done is not None:
        return done
    try:
        tmp = Path(tempfile.mkdtemp(prefix=f".{name}.tmp-", dir=parts))
    except FileNotFoundError:
        raise InputError(f"missing on {socket.gethostname()}: the output must be on a file system that every "
                         "worker mounts at the same path", path=parts) from None
    try:
        result = make(tmp)
        if not complete(result):
            shutil.rmtree(tmp, ignore_errors=True)
            return result
        with open(tmp / RESULT, "wb") as fh:
            pickle.dump(result, fh, protocol=pickle.HIGHEST_PROTOCOL)
            fh.flush()
            os.fsync(fh.fileno())
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    try:
        os.rename(tmp, parts / name)
    except OSError:
        shutil.rmtree(tmp, ignore_errors=True)
        done = stored_result(parts, name)
        if done is None:                             # not another attempt that finished first
            raise
        return done
    return result


def dead_attempts(parts: str | Path) -> int:
    """Folders left by task attempts that died before their part was done."""
    parts = Path(parts)
    return sum(1 for p in parts.iterdir() if p.name.startswith(".") and ".tmp-" in p.name) if parts.is_dir() else 0


def clear_dead_attempts(parts: str | Path) -> None:
    """Remove what died attempts (or an interrupted merge) left: before a run starts its tasks, when none of
    them can be running."""
    parts = Path(parts)
    if parts.is_dir():
        for p in parts.iterdir():
            if p.name.startswith("."):
                shutil.rmtree(p, ignore_errors=True)


def merge_parts(parts: str | Path, names: list[str], dest: str | Path) -> None:
    """Move the files of the parts ``names`` into ``dest`` (same relative paths; a folder ``dest`` lacks moves
    whole), then remove ``parts`` with whatever died attempts left in it. Interrupted, it can be run again: a
    part is taken out of ``parts`` in one step, once its files are in ``dest``."""
    parts, dest = Path(parts), Path(dest)
    for name in names:
        folder = parts / name
        _move_tree(folder, dest, skip={RESULT})
        trash = parts / f".{name}.merged"
        os.rename(folder, trash)
        shutil.rmtree(trash)
    shutil.rmtree(parts, ignore_errors=True)


def _move_tree(src: Path, dst: Path, skip: set[str] = frozenset()) -> None:
    dst.mkdir(parents=True, exist_ok=True)
    for entry in os.scandir(src):
        if entry.name in skip:
            continue
        target = dst / entry.name
        if entry.is_dir(follow_symlinks=False) and target.is_dir():
            _move_tree(Path(entry.path), target)
        else:
            os.replace(entry.path, target)
