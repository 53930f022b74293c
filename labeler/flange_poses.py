"""Flange poses instead of joint readings: ``poses.csv`` (docs/formats.md), what a controller or ROS (tf)
logs when there is no robot model at hand.

One row per frame: ``frame,x,y,z,qx,qy,qz,qw``: ``T_base_flange``, the flange's pose in the robot's base
frame (p_base = T_base_flange @ p_flange): its position in metres and its rotation as a unit quaternion in
(x, y, z, w) order (scipy's and ROS's; not w first).
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from .dataset import atomic_file
from .errors import InputError
from .transforms import make_transform

POSES_CSV = "poses.csv"
COLUMNS = ("frame", "x", "y", "z", "qx", "qy", "qz", "qw")
UNIT_TOLERANCE = 1e-3      # |norm(q) - 1| allowed (rounding in a log), more is not a unit quaternion


def read_flange_poses(csv_path: str | Path) -> dict[int, np.ndarray]:
    """frame -> ``T_base_flange`` (4x4, m) of a poses.csv; InputError naming the file (and the row) for a
    missing file, another header, a non-number, a repeated frame or a quaternion that is not a unit one."""
    path = Path(csv_path)
    if not path.is_file():
        raise InputError(f"{POSES_CSV} not found", path=path)
    with path.open(newline="") as f:
        rows = list(csv.reader(f))
    if not rows or tuple(c.strip() for c in rows[0]) != COLUMNS:
        raise InputError(f"the header must be {','.join(COLUMNS)} (T_base_flange: position in m, unit quaternion "
                         "in x, y, z, w order)", path=path)
    poses: dict[int, np.ndarray] = {}
    for line, row in enumerate(rows[1:], start=2):
        if not row or not any(c.strip() for c in row):
            continue
        if len(row) != len(COLUMNS):
            raise InputError(f"row {line} has {len(row)} values, the header {len(COLUMNS)}", path=path)
        try:
            frame = int(row[0])
            values = np.array([float(c) for c in row[1:]])
        except ValueError:
            raise InputError(f"row {line} holds a value that is not a number", path=path) from None
        if not np.all(np.isfinite(values)):
            raise InputError(f"row {line} holds a value that is not finite", path=path)
        if frame in poses:
            raise InputError(f"frame {frame} appears twice (row {line})", path=path)
        norm = float(np.linalg.norm(values[3:]))
        if abs(norm - 1.0) > UNIT_TOLERANCE:
            raise InputError(f"row {line}: the quaternion (qx, qy, qz, qw) has norm {norm:.4g}, not 1: poses.csv "
                             "needs a unit quaternion in x, y, z, w order", path=path)
        poses[frame] = make_transform(Rotation.from_quat(values[3:] / norm).as_matrix(), values[:3])
    if not poses:
        raise InputError(f"{POSES_CSV} has no frames", path=path)
    return poses


def write_flange_poses(csv_path: str | Path, poses: dict[int, np.ndarray]) -> Path:
    """Write ``poses`` (frame -> T_base_flange) as a poses.csv, atomically; returns the path."""
    path = Path(csv_path)
    with atomic_file(path) as tmp:
        with tmp.open("w", newline="") as f:
            w = csv.writer(f)
            w.writerow(COLUMNS)
            for frame in sorted(poses):
                T = np.asarray(poses[frame], float)
                q = Rotation.from_matrix(T[:3, :3]).as_quat()
                w.writerow([frame, *(f"{v:.9f}" for v in T[:3, 3]), *(f"{v:.12f}" for v in q)])
    return path
