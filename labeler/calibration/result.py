"""The calibration record of docs/formats.md (calibration.json), for a fixed camera or a camera on the hand."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..transforms import as_matrix, invert
from .mount import EYE_IN_HAND, EYE_TO_HAND, MOUNTS

TRANSFORM_KEYS = ("T_camera_base", "T_flange_marker", "T_flange_camera", "T_base_target")


@dataclass(frozen=True)
class CameraOnFlange:
    """A camera that moves with the robot (eye-in-hand), placed by its pose on the flange."""

    T_flange_camera: np.ndarray

    def T_camera_base(self, T_base_flange: np.ndarray) -> np.ndarray:
        """The camera's pose at one flange pose: ``inv(T_base_flange @ T_flange_camera)``."""
        return invert(np.asarray(T_base_flange, float) @ self.T_flange_camera)


@dataclass
class Calibration:
    """Eye-to-hand (``mount`` ``eye_to_hand``, a fixed camera): ``T_camera_base`` and ``T_flange_marker`` when
    known. Eye-in-hand (``eye_in_hand``, the camera on the flange): ``T_flange_camera`` and ``T_base_target``
    when known; each frame's ``T_camera_base`` follows from its flange pose. Plus the solver's figures."""

    T_camera_base: np.ndarray | None
    T_flange_marker: np.ndarray | None = None
    extra: dict = field(default_factory=dict)
    mount: str = EYE_TO_HAND
    T_flange_camera: np.ndarray | None = None
    T_base_target: np.ndarray | None = None

    def to_json(self) -> dict:
        data = dict(self.extra)
        data["mount"] = self.mount
        for key in TRANSFORM_KEYS:
            if getattr(self, key) is not None:
                data[key] = np.asarray(getattr(self, key)).tolist()
        return data

    @classmethod
    def from_json(cls, data: dict) -> "Calibration":
        mount = data.get("mount", EYE_TO_HAND)
        if mount not in MOUNTS:
            raise ValueError(f"'mount' must be one of {', '.join(MOUNTS)}, got {mount!r}")
        need = "T_camera_base" if mount == EYE_TO_HAND else "T_flange_camera"
        if need not in data:
            raise ValueError(f"no '{need}' (a {mount.replace('_', '-')} calibration needs it)")
        T = {k: as_matrix(data[k], k) if data.get(k) else None for k in TRANSFORM_KEYS}
        extra = {k: v for k, v in data.items() if k not in TRANSFORM_KEYS + ("mount",)}
        return cls(T["T_camera_base"], T["T_flange_marker"], extra, mount, T["T_flange_camera"], T["T_base_target"])

    def camera_placement(self) -> np.ndarray | CameraOnFlange:
        """What labelling needs: the fixed ``T_camera_base``, or the camera's pose on the flange."""
        return self.T_camera_base if self.mount == EYE_TO_HAND else CameraOnFlange(self.T_flange_camera)


def load_calibration(path: str | Path) -> Calibration:
    """Read calibration.json; InputError naming the file and the problem."""
    from ..session import read_json

    path = Path(path)
    data = read_json(path, "calibration.json")
    try:
        return Calibration.from_json(data)
    except ValueError as exc:
        raise InputError(str(exc), path=path) from None


def fixed_camera(calibration: Calibration, path: str | Path, what: str) -> np.ndarray:
    """``T_camera_base`` of a fixed-camera calibration; InputError naming the file for an eye-in-hand one."""
    if calibration.mount == EYE_IN_HAND:
        raise InputError(f"{what} needs a fixed camera (eye-to-hand), this calibration is eye-in-hand", path=path)
    return calibration.T_camera_base


def save_calibration(path: str | Path, calibration: Calibration) -> None:
    from ..dataset import atomic_file

    with atomic_file(path) as tmp:
        tmp.write_text(json.dumps(calibration.to_json(), indent=2) + "\n")
