"""Read and validate a recording session (docs/formats.md): session.json, joints.csv, rgb/, depth/.

Errors are ``InputError`` naming the file, the frame and the problem. Session-level problems always raise;
frame-level problems (a bad row, a missing or unreadable image) are collected per frame so a caller can
skip those frames (``--skip-bad-frames``) or stop at the first.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from .camera import CameraIntrinsics
from .errors import InputError
from .robots import RobotSpec, resolve_robot


@dataclass(frozen=True)
class Frame:
    """One frame of a session: index, joint values (rad, registry order), optional stamp (s), image paths."""

    index: int
    q: np.ndarray
    rgb: Path
    depth: Path | None
    stamp: float | None = None


@dataclass
class Session:
    """A validated session. ``bad_frames`` maps frame index to the problem found while reading."""

    path: Path
    robot: RobotSpec
    camera: CameraIntrinsics
    depth_unit_m: float
    frames: list[Frame]
    marker: dict | None = None
    bad_frames: dict[int, InputError] = field(default_factory=dict)
    raw: dict = field(default_factory=dict)

    @property
    def name(self) -> str:
        return self.path.name


def read_json(path: Path, what: str) -> dict:
    """A JSON object from ``path``; InputError naming the file if missing, unreadable or not an object."""
    if not path.is_file():
        raise InputError(f"{what} not found", path=path)
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read {what}: {exc}", path=path) from None
    except json.JSONDecodeError as exc:
        raise InputError(f"malformed JSON at line {exc.lineno} column {exc.colno}: {exc.msg}", path=path) from None
    if not isinstance(data, dict):
        raise InputError(f"{what} must hold a JSON object", path=path)
    return data


def load_session(path: str | Path, robot_override: RobotSpec | None = None,
                 lower_limits: np.ndarray | None = None, upper_limits: np.ndarray | None = None,
                 need_depth: bool = True) -> Session:
    """Read a session folder; joint values are checked against ``lower/upper_limits`` when given. With
    ``need_depth`` a missing depth/ folder or depth image is an error, else such frames have ``depth`` None."""
    path = Path(path)
    if not path.is_dir():
        raise InputError("session folder not found", path=path)
    meta_path = path / "session.json"
    meta = read_json(meta_path, "session.json")
    try:
        robot = robot_override or resolve_robot(meta.get("robot"), base_dir=path)
        camera = CameraIntrinsics.from_json(meta.get("camera"))
    except ValueError as exc:  # InputError too: named after session.json unless it names its own file (a URDF)
        if isinstance(exc, InputError) and exc.path is not None:
            raise
        raise InputError(str(exc), path=meta_path) from None
    unit = meta.get("depth_unit_m", 0.001)
    if isinstance(unit, bool) or not isinstance(unit, (int, float)) or not unit > 0:
        raise InputError(f"'depth_unit_m' must be a positive number, got {unit!r}", path=meta_path)
    marker = meta.get("marker")
    if marker is not None and not isinstance(marker, dict):
        raise InputError("'marker' must be an object", path=meta_path)

    frames, bad = _read_joints(path / "joints.csv", robot.dof, robot.name, robot.joints, lower_limits, upper_limits)
    rgb_dir, depth_dir = path / "rgb", path / "depth"
    if not rgb_dir.is_dir():
        raise InputError("session has no rgb/ folder", path=path)
    if need_depth and not depth_dir.is_dir():
        raise InputError("session has no depth/ folder (registered depth is needed here)", path=path)
    listed = {f.index for f in frames} | set(bad)
    for image in sorted(rgb_dir.glob("*.png")):
        if image.stem.isdigit() and int(image.stem) not in listed:
            index = int(image.stem)
            bad[index] = InputError("image has no row in joints.csv", path=image, frame=index)
    out = []
    for f in frames:
        rgb = rgb_dir / f"{f.index:06d}.png"
        depth = depth_dir / f"{f.index:06d}.png" if depth_dir.is_dir() else None
        if not rgb.is_file():
            bad[f.index] = InputError("joints.csv has this frame but its image is missing", path=rgb, frame=f.index)
            continue
        if need_depth and not depth.is_file():
            bad[f.index] = InputError("depth image is missing", path=depth, frame=f.index)
            continue
        out.append(Frame(f.index, f.q, rgb, depth if depth is not None and depth.is_file() else None, f.stamp))
    return Session(path, robot, camera, float(unit), out, marker, dict(sorted(bad.items())), meta)


def joints_csv_columns(csv_path: Path) -> int:
    """The number of joint columns of a joints.csv's header (InputError naming the file if unreadable)."""
    try:
        header = next(csv.reader(csv_path.read_text().splitlines()[:1]), [])
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot read: {exc}", path=csv_path) from None
    header = [h.strip() for h in header]
    if not header or header[0] != "frame":
        raise InputError("first line must be the header 'frame,[stamp,]q0,...'", path=csv_path)
    return len(header) - 1 - int(len(header) > 1 and header[1] == "stamp")


def read_joint_readings(csv_path: str | Path, dof: int, robot_name: str = "the robot") -> dict[int, np.ndarray]:
    """frame -> q (rad) of a joints.csv (docs/formats.md) with ``dof`` joint columns; InputError naming the file
    and line for any bad row."""
    csv_path = Path(csv_path)
    frames, bad = _read_joints(csv_path, dof, robot_name, tuple(f"q{i}" for i in range(dof)), None, None)
    if bad:
        raise next(iter(bad.values()))
    return {f.index: f.q for f in frames}


def _read_joints(csv_path: Path, dof: int, robot_name: str, joint_names, lower: np.ndarray | None,
                 upper: np.ndarray | None) -> tuple[list[Frame], dict[int, InputError]]:
    if not csv_path.is_file():
        raise InputError("joints.csv not found", path=csv_path)
    try:
        rows = list(csv.reader(csv_path.read_text().splitlines()))
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise InputError(f"cannot read: {exc}", path=csv_path) from None
    if not rows or not rows[0] or rows[0][0].strip() != "frame":
        raise InputError("first line must be the header 'frame,[stamp,]q0,...'", path=csv_path)
    header = [h.strip() for h in rows[0]]
    has_stamp = len(header) > 1 and header[1] == "stamp"
    n_q = len(header) - 1 - int(has_stamp)
    if n_q != dof:
        raise InputError(f"header has {n_q} joint columns, {robot_name} has {dof} joints", path=csv_path)
    frames, bad, seen = [], {}, set()
    for line_no, row in enumerate(rows[1:], start=2):
        if not row or all(not c.strip() for c in row):
            continue
        try:
            index = int(row[0])
            if index < 0:
                raise ValueError
        except ValueError:
            raise InputError(f"line {line_no}: frame '{row[0]}' is not a non-negative integer",
                             path=csv_path) from None
        if index in seen:
            raise InputError(f"line {line_no}: frame {index} appears twice", path=csv_path)
        seen.add(index)
        values = row[1:]
        if len(values) != len(header) - 1:
            bad[index] = InputError(f"line {line_no} has {len(values) - int(has_stamp)} joint values, "
                                    f"{robot_name} has {dof} joints", path=csv_path, frame=index)
            continue
        try:
            numbers = [float(v) for v in values]
        except ValueError:
            bad[index] = InputError(f"line {line_no} has a value that is not a number", path=csv_path, frame=index)
            continue
        stamp = numbers[0] if has_stamp else None
        q = np.array(numbers[int(has_stamp):])
        if not all(math.isfinite(v) for v in numbers):
            bad[index] = InputError(f"line {line_no} has NaN or infinite values", path=csv_path, frame=index)
            continue
        if lower is not None and upper is not None:
            out = np.flatnonzero((q < lower - 1e-6) | (q > upper + 1e-6))
            if out.size:
                j = int(out[0])
                bad[index] = InputError(
                    f"line {line_no}: {joint_names[j]} = {q[j]:.4f} rad is outside its limits "
                    f"[{lower[j]:.4f}, {upper[j]:.4f}]", path=csv_path, frame=index)
                continue
        frames.append(Frame(index, q, Path(), None, stamp))
    if not frames and not bad:
        raise InputError("joints.csv has no frames", path=csv_path)
    return frames, bad


def read_rgb(path: Path, camera: CameraIntrinsics, frame: int | None = None) -> np.ndarray:
    """An 8-bit RGB (or grey, returned as RGB) image of the camera's size; InputError otherwise."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("cannot read the PNG (missing or corrupt)", path=path, frame=frame)
    if image.dtype != np.uint8:
        raise InputError(f"colour image must be 8-bit, got {image.dtype}", path=path, frame=frame)
    _check_size(image, camera, path, frame)
    if image.ndim == 2:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2RGB)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2RGB)
    return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def read_depth(path: Path, camera: CameraIntrinsics, depth_unit_m: float, frame: int | None = None) -> np.ndarray:
    """Depth (m, float32, 0 = no reading) from a 16-bit PNG of the camera's size; InputError otherwise."""
    image = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if image is None:
        raise InputError("cannot read the PNG (missing or corrupt)", path=path, frame=frame)
    if image.dtype != np.uint16 or image.ndim != 2:
        raise InputError(f"depth must be a 16-bit single-channel PNG, got {image.dtype} with "
                         f"{1 if image.ndim == 2 else image.shape[2]} channel(s)", path=path, frame=frame)
    _check_size(image, camera, path, frame)
    return image.astype(np.float32) * np.float32(depth_unit_m)


def _check_size(image: np.ndarray, camera: CameraIntrinsics, path: Path, frame: int | None) -> None:
    h, w = image.shape[:2]
    if (w, h) != (camera.width, camera.height):
        raise InputError(f"image is {w}x{h}, the camera is {camera.width}x{camera.height}", path=path, frame=frame)
