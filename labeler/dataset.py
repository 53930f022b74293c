"""Labelled datasets (docs/formats.md): dataset.json, samples.jsonl, rgb/ depth/ mask/.

Extensions to the contract (all optional for readers): each sample also has ``session``, ``frame``,
``base_px``, ``base_visibility`` and ``occlusion_checked`` (False for a frame labelled without a depth image:
its mask is the whole rendered robot and its in-frame visibilities are ``unknown``; samples written before
the key existed had depth and read as True); dataset.json has ``sessions`` (name -> source path, frames,
skipped) and ``label_config``. Image paths are ``rgb/<session>/<frame>.png`` so several sessions share one
dataset.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from dataclasses import asdict, dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .errors import InputError


@dataclass
class Sample:
    """One labelled frame; paths are relative to the dataset folder, positions in the camera frame (m)."""

    id: str
    robot: str
    rgb: str
    depth: str | None
    mask: str
    q: list[float]
    joints_camera_m: list[list[float]]
    base_camera_m: list[float]
    joints_px: list[list[float | None]]
    joint_visibility: list[str]
    session: str = ""
    frame: int = -1
    base_px: list[float | None] = field(default_factory=list)
    base_visibility: str = "visible"
    occlusion_checked: bool = True       # False: no depth image, mask not cut, in-frame points "unknown"

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> "Sample":
        """A sample from its samples.jsonl object; TypeError for a wrongly typed ``occlusion_checked``."""
        known = {k: data[k] for k in cls.__dataclass_fields__ if k in data}
        if not isinstance(known.get("occlusion_checked", True), bool):
            raise TypeError(f"'occlusion_checked' must be true or false, got {known['occlusion_checked']!r}")
        return cls(**known)


@dataclass
class Dataset:
    """A dataset read back: its folder, dataset.json content and samples."""

    path: Path
    meta: dict
    samples: list[Sample]

    @property
    def camera(self) -> dict:
        return self.meta["camera"]

    def image_path(self, relative: str) -> Path:
        return self.path / relative

    def load_mask(self, sample: Sample) -> np.ndarray:
        mask = cv2.imread(str(self.path / sample.mask), cv2.IMREAD_UNCHANGED)
        if mask is None:
            raise InputError("cannot read mask", path=self.path / sample.mask)
        return mask > 127

    def load_rgb(self, sample: Sample) -> np.ndarray:
        image = cv2.imread(str(self.path / sample.rgb), cv2.IMREAD_COLOR)
        if image is None:
            raise InputError("cannot read image", path=self.path / sample.rgb)
        return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_dataset(path: str | Path) -> Dataset:
    """Read a labelled dataset folder; InputError naming the file on problems."""
    path = Path(path)
    meta_path = path / "dataset.json"
    if not meta_path.is_file():
        raise InputError("dataset.json not found (not an armsight dataset)", path=path)
    try:
        meta = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise InputError(f"malformed JSON: {exc.msg} at line {exc.lineno}", path=meta_path) from None
    samples = []
    lines_path = path / "samples.jsonl"
    if not lines_path.is_file():
        raise InputError("samples.jsonl not found", path=path)
    for n, line in enumerate(lines_path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            samples.append(Sample.from_json(json.loads(line)))
        except (json.JSONDecodeError, TypeError) as exc:
            raise InputError(f"line {n} is not a valid sample: {exc}", path=lines_path) from None
    return Dataset(path, meta, samples)


def current_umask() -> int:
    """The process's umask (read by setting and restoring it)."""
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def _fsync_dir(folder: Path) -> None:
    """Make a rename in ``folder`` durable (no-op where directories cannot be opened, e.g. Windows)."""
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def _exchange(a: Path, b: Path) -> bool:
    """Swap two paths in one step (Linux renameat2 RENAME_EXCHANGE); False where that is not available."""
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        renameat2 = libc.renameat2
    except (OSError, AttributeError):
        return False
    at_fdcwd, rename_exchange = -100, 2
    return renameat2(at_fdcwd, os.fsencode(a), at_fdcwd, os.fsencode(b), rename_exchange) == 0


RESUME_KEY = ".resume-key"


def partial_folder(out: str | Path) -> Path:
    """Where ``atomic_folder(out, resume=...)`` keeps an unfinished output: ``.<name>.partial`` beside it."""
    out = Path(out)
    return out.with_name(f".{out.name}.partial")


@contextlib.contextmanager
def atomic_folder(out: str | Path, overwrite: bool = False, resume: str | None = None):
    """Yield a temporary folder beside ``out``; on success it replaces ``out``, on error it is removed.

    The folder gets the mode the umask gives (0755 under umask 022). An existing ``out`` is swapped with the
    new one in one step where the system can (Linux), else renamed aside and put back if the new one cannot
    take its place; it is removed only once the new one is in place.

    ``resume``, a key naming what is being made: the temporary folder is then ``partial_folder(out)`` and an
    error leaves it in place, so that a later call with the same key gets it back with what it holds (with
    another key it starts empty).
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError("output already exists (use $overwrite to replace it)", path=out)
    out.parent.mkdir(parents=True, exist_ok=True)
    if resume is None:
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    else:
        tmp = partial_folder(out)
        key = tmp / RESUME_KEY
        if tmp.is_dir() and not (key.is_file() and key.read_text() == resume):
            shutil.rmtree(tmp)
        tmp.mkdir(exist_ok=True)
        key.write_text(resume)
    try:
        os.chmod(tmp, 0o777 & ~current_umask())
        yield tmp
    except BaseException:
        if resume is None:
            shutil.rmtree(tmp, ignore_errors=True)
        raise
    if resume is not None:
        (tmp / RESUME_KEY).unlink()
    if out.exists() and out.is_dir() and not out.is_symlink() and _exchange(tmp, out):
        shutil.rmtree(tmp, ignore_errors=True)          # tmp now holds the old output
    elif out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        os.replace(out, old)
        try:
            os.replace(tmp, out)
        except BaseException:
            os.replace(old, out)
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink()
    else:
        os.replace(tmp, out)
    _fsync_dir(out.parent)


@contextlib.contextmanager
def atomic_file(out: str | Path, overwrite: bool = True):
    """Yield a temporary path beside file ``out``, renamed to ``out`` on success, removed on error.

    The file gets the mode the umask gives (0644 under umask 022) and is flushed to disk (fsync, then the
    folder) before and after the rename, so a checkpoint or calibration survives a power loss whole.
    """
    out = Path(out)
    if out.exists() and not overwrite:
        raise InputError("output already exists (use $overwrite to replace it)", path=out)
    out.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{out.name}.tmp-", suffix=out.suffix, dir=out.parent)
    os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, 0o666 & ~current_umask())
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    os.replace(tmp, out)
    _fsync_dir(out.parent)


def link_or_copy(src: Path, dst: Path) -> None:
    """Hard-link ``src`` to ``dst`` (same file system), else copy it."""
    dst.parent.mkdir(parents=True, exist_ok=True)
    try:
        os.link(src, dst)
    except OSError:
        shutil.copy2(src, dst)


def write_image(path: str | Path, image: np.ndarray, params: list[int] | None = None) -> None:
    """cv2.imwrite that fails loudly: InputError naming the file when it cannot be written."""
    path = Path(path)
    try:
        ok = cv2.imwrite(str(path), image, params or [])
    except cv2.error:                      # an unknown extension raises instead of returning False
        ok = False
    if not ok:
        raise InputError("cannot write image (missing folder, no permission, full disk or unknown extension)",
                         path=path)


def write_mask(path: Path, mask: np.ndarray) -> None:
    """8-bit PNG, 255 robot, 0 not robot."""
    path.parent.mkdir(parents=True, exist_ok=True)
    write_image(path, mask.astype(np.uint8) * 255, [cv2.IMWRITE_PNG_COMPRESSION, 1])


def write_dataset_files(folder: Path, meta: dict, samples: list[Sample]) -> None:
    """Write dataset.json and samples.jsonl into ``folder``."""
    meta = dict(meta, count=len(samples))
    (folder / "dataset.json").write_text(json.dumps(meta, indent=2) + "\n")
    with open(folder / "samples.jsonl", "w") as fh:
        for s in samples:
            fh.write(json.dumps(s.to_json(), allow_nan=False) + "\n")


IMAGE_FOLDERS = ("rgb", "mask", "depth")


def sample_session(line: str) -> str:
    """The recording (session) of one samples.jsonl line: its id's first part."""
    return json.loads(line)["id"].split("/")[0]


def write_subset(source: str | Path, folder: str | Path, lines: list[str]) -> Path:
    """A dataset folder of some of ``source``'s samples (its samples.jsonl ``lines``) that shares its images
    (linked folders), written atomically (replacing ``folder``). dataset.json keeps the sessions and cameras
    of the kept samples and says what it is a subset of."""
    source = Path(source).resolve()
    meta = json.loads((source / "dataset.json").read_text())
    keep = {sample_session(line) for line in lines}
    for key in ("sessions", "cameras"):
        if isinstance(meta.get(key), dict):
            meta[key] = {k: v for k, v in meta[key].items() if k in keep}
    meta["count"] = len(lines)
    meta["subset_of"] = str(source)
    with atomic_folder(folder, overwrite=True) as tmp:
        (tmp / "dataset.json").write_text(json.dumps(meta, indent=1) + "\n")
        (tmp / "samples.jsonl").write_text("".join(line + "\n" for line in lines))
        for sub in IMAGE_FOLDERS:
            if (source / sub).exists():
                (tmp / sub).symlink_to(source / sub, target_is_directory=True)
    return Path(folder)


def recordings_subset(source: str | Path, folder: str | Path, sessions: set[str]) -> Path:
    """``write_subset`` of the samples of the recordings ``sessions``."""
    lines = [line for line in (Path(source) / "samples.jsonl").read_text().splitlines()
             if line.strip() and sample_session(line) in sessions]
    return write_subset(source, folder, lines)
