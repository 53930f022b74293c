"""The calibration record of docs/formats.md (calibration.json)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..transforms import as_matrix


@dataclass
class Calibration:
    """``T_camera_base`` (and ``T_flange_marker`` when known) plus the solver's quality figures."""

    T_camera_base: np.ndarray
    T_flange_marker: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        data = dict(self.extra)
        data["T_camera_base"] = self.T_camera_base.tolist()
        if self.T_flange_marker is not None:
            data["T_flange_marker"] = self.T_flange_marker.tolist()
        return data

    @classmethod
    def from_json(cls, data: dict) -> "Calibration":
        if "T_camera_base" not in data:
            raise ValueError("no 'T_camera_base'")
        T_cb = as_matrix(data["T_camera_base"], "T_camera_base")
        T_fm = as_matrix(data["T_flange_marker"], "T_flange_marker") if data.get("T_flange_marker") else None
        extra = {k: v for k, v in data.items() if k not in ("T_camera_base", "T_flange_marker")}
        return cls(T_cb, T_fm, extra)


def load_calibration(path: str | Path) -> Calibration:
    """Read calibration.json; InputError naming the file and the problem."""
    from ..session import read_json

    path = Path(path)
    data = read_json(path, "calibration.json")
    try:
        return Calibration.from_json(data)
    except ValueError as exc:
        raise InputError(str(exc), path=path) from None


def save_calibration(path: str | Path, calibration: Calibration) -> None:
    from ..dataset import atomic_file

    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(calibration.to_json(), indent=2) + "\n")
