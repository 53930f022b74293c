"""The real protocol: real photographs of registry robots, with joint readings, intrinsics and a camera-to-base
calibration from their source, shipped in ``calibration_data/real/`` (each folder a session with its
``calibration.json``, LICENSE and PROVENANCE.md) and labelled by ``label`` like any RGB-only recording.

No depth comes with them, so the labels' occlusion is unknown (``label`` marks it so); masks are the whole
rendered robot. One fixed camera per recording: ``--readings recording`` applies.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

REAL_ROOT = Path(str(resources.files("armsight.calibration_data") / "real"))
REAL_PROTOCOL = "real"


@dataclass(frozen=True)
class RealData:
    """A labelled dataset of the real recordings: its folder and the stage key of what made it."""

    path: Path
    key: str
    recordings: tuple[str, ...]


def real_recordings(root: Path = REAL_ROOT) -> list[Path]:
    """The shipped real recordings (folders with session.json and calibration.json), sorted by name."""
    return sorted(p for p in Path(root).iterdir()
                  if (p / "session.json").is_file() and (p / "calibration.json").is_file())


def real_datasets(folder: str | Path, root: Path = REAL_ROOT, workers: int = 1) -> RealData:
    """Label the shipped real recordings into ``folder`` (once; re-labelled when a recording or the labeller's
    meshes change) and return the dataset."""
    from armsight.labeler.calibration.result import load_calibration
    from armsight.labeler.labelling import LabelConfig, label_sessions
    from armsight.labeler.meshes import SIMPLIFIED_MESHES

    folder = Path(folder)
    sessions = real_recordings(root)
    if not sessions:
        raise FileNotFoundError(f"{root}: no real recordings (folders with session.json and calibration.json)")
    digest = hashlib.sha256(SIMPLIFIED_MESHES.encode())
    for f in sorted(f for s in sessions for f in s.rglob("*") if f.is_file()):
        digest.update(str(f.relative_to(root)).encode())
        digest.update(f.read_bytes())
    key = digest.hexdigest()[:16]
    dataset, record = folder / "dataset", folder / "real.json"
    current = record.is_file() and json.loads(record.read_text()).get("key") == key and dataset.is_dir()
    if not current:
        t = time.perf_counter()
        calibs = [load_calibration(s / "calibration.json").T_camera_base for s in sessions]
        label_sessions(sessions, calibs, dataset, LabelConfig(workers=workers), overwrite=True)
        record.write_text(json.dumps({"key": key, "recordings": [s.name for s in sessions],
                                      "seconds": time.perf_counter() - t}) + "\n")
    return RealData(dataset, key, tuple(s.name for s in sessions))
