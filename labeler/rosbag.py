"""Import a ROS bag (ROS1 ``.bag`` file, ROS2 folder with sqlite3 or mcap) as a session (docs/formats.md).

Reads with ``rosbags`` (no ROS installation): ``sensor_msgs/Image`` or ``sensor_msgs/CompressedImage`` colour,
``sensor_msgs/Image`` depth (16UC1 mm or 32FC1 m), ``sensor_msgs/CameraInfo`` and ``sensor_msgs/JointState``.

Times are header stamps in integer nanoseconds (the receive time where a header stamp is zero). Each colour
frame is paired one-to-one with the nearest depth frame within the tolerance, and the joint readings
(matched by name to the robot's registry order) are interpolated linearly to the colour stamp between the
readings just before and just after it; both must lie within the tolerance. A colour stamp outside the
joint stream's span takes the end reading if that is within the tolerance. Frames that fail are dropped
and counted by reason.

Intrinsics: raw images take CameraInfo's K and D; rectified ones (an ``image_rect*`` colour topic, or
``rectified=True``) are undistorted already, so they take P's fx, fy, cx, cy with no distortion.

Extension to the contract: session.json gets an ``import_bag`` object (the bag, topics, tolerance, rectified).
"""

from __future__ import annotations

import json
import math
import sqlite3
import struct
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Callable

import cv2
import numpy as np

from .camera import CameraIntrinsics
from .dataset import atomic_folder, write_image
from .errors import InputError
from .robots import RobotSpec, robot_spec

IMAGE = "sensor_msgs/msg/Image"
COMPRESSED = "sensor_msgs/msg/CompressedImage"
CAMERA_INFO = "sensor_msgs/msg/CameraInfo"
JOINT_STATE = "sensor_msgs/msg/JointState"
COLOR_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "mono8")
DEPTH_ENCODINGS = ("16UC1", "32FC1")
DEPTH_UNIT_M = 0.001
TRANSPORTS = ("compressed",)  # image_transport suffixes after the image topic's own name

DROP_NO_DEPTH = "no depth image within tolerance"
DROP_JOINT_GAP = "no joint reading within tolerance on both sides"
DROP_JOINT_SPAN = "outside the joint readings' time span"
DROP_DUPLICATE = "duplicate colour stamp"


@dataclass(frozen=True)
class BagTopics:
    """The topics an import read; ``depth`` is None for a colour-only recording."""

    color: str
    depth: str | None
    info: str
    joints: str
    color_encoding: str = ""
    depth_encoding: str = ""


@dataclass
class ImportStats:
    """What ``import_bag`` wrote: frames, frames dropped by reason, topics, message counts, whether the colour
    images were taken as rectified, and notes for the user."""

    frames: int
    dropped: dict[str, int]
    topics: BagTopics
    color_messages: int
    depth_messages: int
    joint_messages: int
    joint_messages_ignored: int = 0
    rectified: bool = False
    notes: list[str] = field(default_factory=list)

    @property
    def dropped_total(self) -> int:
        return sum(self.dropped.values())


@dataclass(frozen=True)
class ImportBagConfig:
    """The import's settings, written into session.json as ``import_bag``."""

    bag: str
    robot: str
    topics: dict
    tolerance_s: float
    rectified: bool = False


@dataclass
class _Scan:
    """The first read of a bag: image stamps (ns, bag order), the first camera info, joint readings."""

    color_stamps_ns: list[int] = field(default_factory=list)
    depth_stamps_ns: list[int] = field(default_factory=list)
    color_encoding: str = ""
    depth_encoding: str = ""
    info: object | None = None
    joint_stamps_ns: list[int] = field(default_factory=list)
    joint_values: list[np.ndarray] = field(default_factory=list)
    joint_names: set[str] = field(default_factory=set)
    joint_messages: int = 0
    joint_ignored: int = 0


@dataclass
class _Frames:
    """The frames to write, in stamp order: colour stamps, paired depth stamps (or None), joints (rad)."""

    color_stamps_ns: np.ndarray
    depth_stamps_ns: np.ndarray | None
    q: np.ndarray
    dropped: dict[str, int]


# What damaged bag bytes raise inside rosbags besides its own errors (found by truncating and overwriting bytes
# of written bags); rosbags' ROS1 reader checks record sizes with ``assert``.
_BAG_ERRORS: tuple[type[BaseException], ...] = (OSError, EOFError, struct.error, sqlite3.Error, OverflowError,
                                                UnicodeDecodeError, AssertionError)


def _library_errors() -> tuple[type[BaseException], ...]:
    from rosbags.highlevel import AnyReaderError
    from rosbags.rosbag1 import ReaderError as ReaderError1
    from rosbags.rosbag2 import ReaderError as ReaderError2
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    errors = (AnyReaderError, ReaderError1, ReaderError2, SerdeError, TypesysError) + _BAG_ERRORS
    try:
        import apsw  # rosbags' sqlite3 storage reads through apsw, whose errors are not sqlite3's

        errors += (apsw.Error,)
    except ImportError:
        pass
    return errors


def import_bag(bag: str | Path, out: str | Path, robot: str = "ur5", color_topic: str | None = None,
               depth_topic: str | None = None, info_topic: str | None = None, joints_topic: str | None = None,
               tolerance_s: float = 0.05, overwrite: bool = False,
               progress: Callable[[int, int], None] | None = None, rectified: bool | None = None) -> ImportStats:
    """Write the session folder ``out`` from ``bag``; InputError (naming the bag) on bad input.

    ``progress(done, total)`` is called as messages are read (the bag is read twice: stamps, then images).
    ``rectified``: whether the colour images are undistorted already (None: from the topic name, image_rect*).
    """
    bag, out = Path(bag), Path(out)
    spec = robot_spec(robot)
    if not (isinstance(tolerance_s, (int, float)) and math.isfinite(tolerance_s) and tolerance_s > 0):
        raise InputError(f"$tolerance_s must be a positive number of seconds, got {tolerance_s!r}")
    bag = _bag_path(bag)
    if out.resolve() == bag.resolve() or bag.resolve().is_relative_to(out.resolve()):
        raise InputError("the output would replace the bag; choose another $out", path=out)
    tolerance_ns = round(tolerance_s * 1e9)
    errors = _library_errors()
    with atomic_folder(out, overwrite=overwrite) as tmp:
        try:
            with _open_reader(bag) as reader:
                stats, camera = _import(reader, bag, tmp, spec, color_topic, depth_topic, info_topic,
                                        joints_topic, tolerance_ns, progress, rectified)
        except InputError:
            raise
        except errors as exc:
            if isinstance(exc, OSError) and exc.filename and Path(exc.filename).is_relative_to(tmp):
                raise InputError(f"cannot write the session: {exc.strerror}", path=out) from None
            raise InputError(f"cannot read the bag (truncated or corrupt?): {_one_line(exc)}", path=bag) from None
        config = ImportBagConfig(str(bag), spec.name, {k: v for k, v in asdict(stats.topics).items() if v},
                                 float(tolerance_s), stats.rectified)
        session = {"robot": spec.name, "camera": camera.to_json(), "depth_unit_m": DEPTH_UNIT_M,
                   "import_bag": asdict(config)}
        (tmp / "session.json").write_text(json.dumps(session, indent=2) + "\n")
    return stats


def _one_line(exc: BaseException) -> str:
    text = " ".join(str(exc).split()) or type(exc).__name__
    return text if len(text) < 300 else text[:297] + "..."


def _bag_path(bag: Path) -> Path:
    """``bag`` if it looks like a ROS1 .bag file, a ROS2 folder or a ROS2 storage file; InputError otherwise."""
    if not bag.exists():
        raise InputError("bag not found", path=bag)
    if bag.is_dir():
        if bag.suffix == ".bag":  # rosbags' AnyReader takes any *.bag path for a ROS1 file
            raise InputError("a ROS2 bag folder must not be named *.bag; rename it", path=bag)
        if not (bag / "metadata.yaml").is_file():
            raise InputError("not a ROS bag: a ROS2 bag folder holds metadata.yaml (a ROS1 bag is a .bag file)",
                             path=bag)
        return bag
    if bag.suffix == ".bag":
        with open(bag, "rb") as fh:
            magic = fh.read(13)
        if magic != b"#ROSBAG V2.0\n":
            raise InputError("not a ROS1 bag (the file does not start with '#ROSBAG V2.0')", path=bag)
        return bag
    if bag.suffix in (".db3", ".mcap"):
        return bag
    raise InputError("not a ROS bag: give a ROS1 .bag file or a ROS2 bag folder (metadata.yaml with .db3 or "
                     ".mcap)", path=bag)


def _open_reader(bag: Path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    # The default typestore is used only by ROS2 bags that carry no message definitions (older sqlite3 bags).
    default = None if bag.suffix == ".bag" else get_typestore(Stores.ROS2_HUMBLE)
    return AnyReader([bag], default_typestore=default)


def _import(reader, bag: Path, folder: Path, spec: RobotSpec, color_topic, depth_topic, info_topic,
            joints_topic, tolerance_ns: int, progress, rectified: bool | None
            ) -> tuple[ImportStats, CameraIntrinsics]:
    """Read the bag twice (stamps and joints, then the frames kept) and write rgb/, depth/, joints.csv."""
    topics = _choose_topics(reader, bag, spec, color_topic, depth_topic, info_topic, joints_topic)
    by_topic = reader.topics
    image_connections = [c for t in (topics.color, topics.depth) if t for c in by_topic[t].connections]
    other_connections = [c for t in (topics.info, topics.joints) for c in by_topic[t].connections]
    total = sum(c.msgcount for c in other_connections) + 2 * sum(c.msgcount for c in image_connections)
    counter = _Counter(progress, total)

    scan = _scan(reader, image_connections + other_connections, topics, spec, counter)
    if not scan.color_stamps_ns:
        raise InputError(f"colour topic {topics.color} has no messages", path=bag)
    if scan.info is None:
        raise InputError(f"camera info topic {topics.info} has no messages", path=bag)
    missing = [j for j in spec.joints if j not in scan.joint_names]
    if missing:
        raise InputError(f"joint names on {topics.joints} do not match {spec.name}: missing {', '.join(missing)} "
                         f"(the topic has {', '.join(sorted(scan.joint_names)) or 'no names'})", path=bag)
    if not scan.joint_stamps_ns:
        raise InputError(f"no message on {topics.joints} holds finite positions for all of {spec.name}'s joints",
                         path=bag)
    rectified = is_rectified(topics.color) if rectified is None else rectified
    camera = camera_from_info(scan.info, topics.info, bag, rectified)
    frames = _match(scan, topics.depth is not None, tolerance_ns)
    if frames.color_stamps_ns.size == 0:
        detail = ", ".join(f"{n} {r}" for r, n in frames.dropped.items())
        raise InputError(f"no frame left to write ({detail}; tolerance {tolerance_ns / 1e9:g} s)", path=bag)

    _write_frames(reader, image_connections, topics, frames, camera, bag, folder, counter)
    _write_joints_csv(folder / "joints.csv", frames.color_stamps_ns, frames.q)
    used = BagTopics(topics.color, topics.depth, topics.info, topics.joints, scan.color_encoding,
                     scan.depth_encoding)
    notes = [f"{topics.color} is taken as rectified: intrinsics from P of {topics.info}, no distortion"] \
        if rectified else []
    stats = ImportStats(int(frames.color_stamps_ns.size), frames.dropped, used, len(scan.color_stamps_ns),
                        len(scan.depth_stamps_ns), scan.joint_messages, scan.joint_ignored, rectified, notes)
    return stats, camera


class _Counter:
    """Calls ``progress(done, total)`` as messages are read."""

    def __init__(self, progress, total: int):
        self.progress, self.total, self.done = progress, total, 0

    def step(self) -> None:
        self.done += 1
        if self.progress and (self.done % 20 == 0 or self.done == self.total):
            self.progress(self.done, self.total)


def _scan(reader, connections, topics: BagTopics, spec: RobotSpec, counter: _Counter) -> _Scan:
    """Stamps of every image, the first camera info and every joint reading in the robot's order."""
    scan = _Scan()
    for conn, recv_ns, raw in reader.messages(connections=connections):
        counter.step()
        msg = reader.deserialize(raw, conn.msgtype)
        if conn.topic == topics.joints:
            scan.joint_messages += 1
            names = list(msg.name)
            scan.joint_names.update(names)
            q = _joint_vector(names, np.asarray(msg.position, dtype=float), spec)
            if q is None:
                scan.joint_ignored += 1
            else:
                scan.joint_stamps_ns.append(_stamp_ns(msg, recv_ns))
                scan.joint_values.append(q)
        elif conn.topic == topics.info:
            scan.info = scan.info if scan.info is not None else msg
        elif conn.topic == topics.color:
            scan.color_stamps_ns.append(_stamp_ns(msg, recv_ns))
            scan.color_encoding = scan.color_encoding or _encoding(msg, conn.msgtype)
        else:
            scan.depth_stamps_ns.append(_stamp_ns(msg, recv_ns))
            scan.depth_encoding = scan.depth_encoding or _encoding(msg, conn.msgtype)
    return scan


def _match(scan: _Scan, with_depth: bool, tolerance_ns: int) -> _Frames:
    """Pair colour with depth stamps, interpolate the joints to the colour stamps; count what is dropped."""
    dropped: dict[str, int] = {}
    color = np.asarray(scan.color_stamps_ns, dtype=np.int64)
    color_sorted = np.unique(color)
    _count(dropped, DROP_DUPLICATE, int(color.size - color_sorted.size))
    depth_for = None
    if with_depth:
        depth_sorted = np.unique(np.asarray(scan.depth_stamps_ns, dtype=np.int64))
        pairs = pair_nearest(color_sorted, depth_sorted, tolerance_ns)
        keep = pairs >= 0
        _count(dropped, DROP_NO_DEPTH, int((~keep).sum()))
        color_sorted, depth_for = color_sorted[keep], depth_sorted[pairs[keep]]
    t_joints, first = np.unique(np.asarray(scan.joint_stamps_ns, dtype=np.int64), return_index=True)
    q_joints = np.asarray(scan.joint_values)[first]        # the first reading of a repeated stamp
    q, reasons = interpolate_joints(t_joints, q_joints, color_sorted, tolerance_ns)
    for r in reasons:
        if r is not None:
            _count(dropped, r, 1)
    ok = np.array([r is None for r in reasons], dtype=bool)
    return _Frames(color_sorted[ok], depth_for[ok] if depth_for is not None else None, q[ok], dropped)


def _write_frames(reader, connections, topics: BagTopics, frames: _Frames, camera: CameraIntrinsics, bag: Path,
                  folder: Path, counter: _Counter) -> None:
    """Second read: decode the kept colour and depth images and write them as rgb/ and depth/ PNGs."""
    wanted = {topics.color: {int(t): i for i, t in enumerate(frames.color_stamps_ns)}}
    (folder / "rgb").mkdir()
    if frames.depth_stamps_ns is not None:
        wanted[topics.depth] = {int(t): i for i, t in enumerate(frames.depth_stamps_ns)}
        (folder / "depth").mkdir()
    written: set[tuple[str, int]] = set()
    for conn, recv_ns, raw in reader.messages(connections=connections):
        counter.step()
        msg = reader.deserialize(raw, conn.msgtype)
        stamp = _stamp_ns(msg, recv_ns)
        frame = wanted[conn.topic].get(stamp)
        if frame is None or (conn.topic, stamp) in written:
            continue
        written.add((conn.topic, stamp))
        is_color = conn.topic == topics.color
        try:
            image = (color_image if is_color else depth_image_mm)(msg, conn.msgtype, conn.topic)
        except InputError as exc:
            raise InputError(str(exc), path=bag) from None
        h, w = image.shape[:2]
        if (w, h) != (camera.width, camera.height):
            raise InputError(f"{conn.topic} images are {w}x{h}, the camera info says {camera.width}x"
                             f"{camera.height}" + ("" if is_color else " (depth must be registered to colour)"),
                             path=bag)
        path = folder / ("rgb" if is_color else "depth") / f"{frame:06d}.png"
        write_image(path, image)
    if len(written) != sum(len(v) for v in wanted.values()):
        raise InputError("the second read of the bag did not return every image of the first", path=bag)


def _count(dropped: dict[str, int], reason: str, n: int) -> None:
    if n:
        dropped[reason] = dropped.get(reason, 0) + n


def _stamp_ns(msg, recv_ns: int) -> int:
    """The header stamp (ns); the bag's receive time where the header stamp is zero."""
    stamp = msg.header.stamp
    ns = int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return ns if ns != 0 else int(recv_ns)


# ---- topics -------------------------------------------------------------------------------------------------

def _choose_topics(reader, bag: Path, spec: RobotSpec, color_topic, depth_topic, info_topic,
                   joints_topic) -> BagTopics:
    topics = reader.topics
    listing = ", ".join(f"{name} ({info.msgtype})" for name, info in sorted(topics.items())) or "none"

    def named(topic: str, types: tuple[str, ...], option: str) -> str:
        if topic not in topics:
            raise InputError(f"{option} {topic} is not in the bag; its topics: {listing}", path=bag)
        if topics[topic].msgtype not in types:
            raise InputError(f"{option} {topic} is {topics[topic].msgtype}, expected {' or '.join(types)}",
                             path=bag)
        return topic

    def of_type(*types: str) -> list[str]:
        return sorted(name for name, info in topics.items() if info.msgtype in types and info.msgcount > 0)

    if color_topic:
        named(color_topic, (IMAGE, COMPRESSED), "$color_topic")
    if depth_topic:
        named(depth_topic, (IMAGE,), "$depth_topic")
    images = [t for t in of_type(IMAGE, COMPRESSED) if t not in (color_topic, depth_topic)]
    kinds = {t: _topic_kind(reader, topics[t]) for t in images}
    if not color_topic:
        candidates = [t for t in images if kinds[t][0] == "color"]
        if not candidates:
            found = ", ".join(f"{t} ({kinds[t][1]})" for t in images)
            raise InputError("no colour image topic (sensor_msgs/Image with " + "/".join(COLOR_ENCODINGS)
                             + " or sensor_msgs/CompressedImage)"
                             + (f"; image topics found: {found}" if found else f"; the bag's topics: {listing}"),
                             path=bag)
        if len(candidates) > 1:
            raise InputError(f"several colour image topics: {', '.join(candidates)}; name one with $color_topic",
                             path=bag)
        color_topic = candidates[0]
    if not depth_topic:
        candidates = [t for t in images if kinds[t][0] == "depth" and t != color_topic]
        if len(candidates) > 1:
            raise InputError(f"several depth image topics: {', '.join(candidates)}; name one with $depth_topic "
                             "(depth registered to colour)", path=bag)
        depth_topic = candidates[0] if candidates else None

    if info_topic:
        named(info_topic, (CAMERA_INFO,), "$info_topic")
    else:
        candidates = of_type(CAMERA_INFO)
        if len(candidates) > 1:
            # The colour camera's own info (same namespace) holds the intrinsics depth is registered to.
            beside = [t for t in candidates if t.rsplit("/", 1)[0] == color_topic.rsplit("/", 1)[0]]
            candidates = beside if len(beside) == 1 else candidates
        if not candidates:
            raise InputError(f"no sensor_msgs/CameraInfo topic (the intrinsics); the bag's topics: {listing}",
                             path=bag)
        if len(candidates) > 1:
            raise InputError(f"several camera info topics: {', '.join(candidates)}; name the colour camera's "
                             "with $info_topic", path=bag)
        info_topic = candidates[0]

    if joints_topic:
        named(joints_topic, (JOINT_STATE,), "$joints_topic")
    else:
        candidates = of_type(JOINT_STATE)
        if len(candidates) > 1:
            matching = [t for t in candidates if _has_joints(reader, topics[t], spec)]
            candidates = matching if len(matching) == 1 else candidates
        if not candidates:
            raise InputError(f"no sensor_msgs/JointState topic (the joint readings); the bag's topics: {listing}",
                             path=bag)
        if len(candidates) > 1:
            raise InputError(f"several joint state topics: {', '.join(candidates)}; name one with $joints_topic",
                             path=bag)
        joints_topic = candidates[0]
    return BagTopics(color_topic, depth_topic, info_topic, joints_topic)


def _first_message(reader, info):
    messages = reader.messages(connections=info.connections)
    try:
        conn, _, raw = next(messages)
    except StopIteration:
        return None, info.msgtype
    finally:
        messages.close()
    return reader.deserialize(raw, conn.msgtype), conn.msgtype


def _topic_kind(reader, info) -> tuple[str, str]:
    """('color' | 'depth' | 'other', encoding) from the topic's first message."""
    msg, msgtype = _first_message(reader, info)
    if msg is None:
        return "other", "no messages"
    encoding = _encoding(msg, msgtype)
    if msgtype == COMPRESSED:
        return ("other" if "compresseddepth" in encoding.lower() else "color"), encoding
    if encoding in COLOR_ENCODINGS:
        return "color", encoding
    if encoding in DEPTH_ENCODINGS:
        return "depth", encoding
    return "other", encoding


def _encoding(msg, msgtype: str) -> str:
    return str(msg.format) if msgtype == COMPRESSED else str(msg.encoding)


def _has_joints(reader, info, spec: RobotSpec) -> bool:
    msg, _ = _first_message(reader, info)
    return msg is not None and set(spec.joints) <= set(msg.name)


# ---- camera, joints, images ---------------------------------------------------------------------------------

def is_rectified(topic: str) -> bool:
    """True for a rectified image topic: its own name (before a ``/compressed`` transport) starts with
    ``image_rect`` (image_rect, image_rect_color, image_rect_raw)."""
    parts = [p for p in topic.split("/") if p]
    if len(parts) > 1 and parts[-1] in TRANSPORTS:
        parts = parts[:-1]
    return bool(parts) and parts[-1].startswith("image_rect")


def camera_from_info(msg, topic: str, bag: Path, rectified: bool = False) -> CameraIntrinsics:
    """CameraIntrinsics (OpenCV k1 k2 p1 p2 k3) from a CameraInfo message (ROS1 ``K``/``D`` or ROS2 ``k``/``d``);
    for ``rectified`` images P's intrinsics with no distortion (the images are undistorted already)."""
    if int(msg.width) <= 0 or int(msg.height) <= 0:
        raise InputError(f"camera info on {topic} has image size {msg.width}x{msg.height}", path=bag)
    if rectified:
        return _camera_from_projection(msg, topic, bag)
    K = np.asarray(msg.k if hasattr(msg, "k") else msg.K, dtype=float)
    D = np.asarray(msg.d if hasattr(msg, "d") else msg.D, dtype=float).ravel()
    fx, cx, fy, cy = K[0], K[2], K[4], K[5]
    if not (fx > 0 and fy > 0) or not np.all(np.isfinite(K)):
        raise InputError(f"camera info on {topic} has no calibration (K = {K.tolist()})", path=bag)
    model = str(msg.distortion_model)
    if not np.all(np.isfinite(D)):
        raise InputError(f"camera info on {topic} has non-finite distortion {D.tolist()}", path=bag)
    if D.size and np.any(D != 0):
        if model not in ("plumb_bob", "rational_polynomial"):
            raise InputError(f"camera info on {topic} uses distortion model '{model}'; supported: plumb_bob, "
                             "rational_polynomial (k1 k2 p1 p2 k3)", path=bag)
        if np.any(D[5:] != 0):
            raise InputError(f"camera info on {topic} ({model}) has non-zero coefficients beyond k1 k2 p1 p2 k3 "
                             f"({D[5:].tolist()}); sessions hold those five only", path=bag)
    dist = np.zeros(5)
    dist[:min(5, D.size)] = D[:5]
    return CameraIntrinsics(int(msg.width), int(msg.height), float(fx), float(fy), float(cx), float(cy),
                            tuple(float(d) for d in dist))


def _camera_from_projection(msg, topic: str, bag: Path) -> CameraIntrinsics:
    """The rectified camera of a CameraInfo: fx = P[0], cx = P[2], fy = P[5], cy = P[6], no distortion."""
    P = np.asarray(msg.p if hasattr(msg, "p") else msg.P, dtype=float).ravel()
    if P.size != 12 or not np.any(P):
        raise InputError(f"camera info on {topic} has no projection matrix P (all zero), which rectified images "
                         "need; pass $raw if the colour images are not rectified", path=bag)
    fx, cx, fy, cy = P[0], P[2], P[5], P[6]
    if not (fx > 0 and fy > 0) or not np.all(np.isfinite(P)):
        raise InputError(f"camera info on {topic} has no usable projection matrix P ({P.tolist()})", path=bag)
    return CameraIntrinsics(int(msg.width), int(msg.height), float(fx), float(fy), float(cx), float(cy),
                            (0.0,) * 5)


def _joint_vector(names: list[str], positions: np.ndarray, spec: RobotSpec) -> np.ndarray | None:
    """Positions in the robot's registry order, or None if a robot joint is absent or not finite."""
    if len(positions) < len(names):
        return None
    index = {n: i for i, n in enumerate(names)}
    if not all(j in index for j in spec.joints):
        return None
    q = positions[[index[j] for j in spec.joints]]
    return q if np.all(np.isfinite(q)) else None


def pair_nearest(a_ns: np.ndarray, b_ns: np.ndarray, tolerance_ns: int) -> np.ndarray:
    """For each sorted stamp in ``a_ns``, the index into sorted ``b_ns`` it is paired with, or -1.

    Pairs are one-to-one, taken closest first, and at most ``tolerance_ns`` apart.
    """
    a_ns, b_ns = np.asarray(a_ns, dtype=np.int64), np.asarray(b_ns, dtype=np.int64)
    candidates = []
    for i, t in enumerate(a_ns):
        lo = np.searchsorted(b_ns, t - tolerance_ns, side="left")
        hi = np.searchsorted(b_ns, t + tolerance_ns, side="right")
        candidates += [(abs(int(b_ns[j]) - int(t)), i, j) for j in range(lo, hi)]
    out = np.full(a_ns.size, -1, dtype=np.int64)
    used = set()
    for _, i, j in sorted(candidates):
        if out[i] < 0 and j not in used:
            out[i] = j
            used.add(j)
    return out


def interpolate_joints(t_ns: np.ndarray, q: np.ndarray, stamps_ns: np.ndarray, tolerance_ns: int
                       ) -> tuple[np.ndarray, list[str | None]]:
    """Joint values (registry order) at each stamp, linear between the readings before and after it.

    ``t_ns`` is sorted and unique, ``q`` is (len(t_ns), dof). The reason is None where a value was found,
    else why the frame is dropped (then its row is NaN).
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    stamps = np.asarray(stamps_ns, dtype=np.int64).reshape(-1)
    q = np.asarray(q, dtype=float)
    i = np.searchsorted(t_ns, stamps, side="left")
    exact = (i < len(t_ns)) & (t_ns[np.minimum(i, len(t_ns) - 1)] == stamps)
    # outside the span: the end reading within the tolerance
    before, after = (i == 0) & ~exact, i == len(t_ns)
    outside = before | after
    end_gap = np.where(before, t_ns[0] - stamps, stamps - t_ns[-1])
    span_bad = outside & (end_gap > tolerance_ns)
    # inside: a reading within the tolerance on both sides (integer nanoseconds, compared exactly)
    inside = ~exact & ~outside
    lo, hi = np.clip(i - 1, 0, len(t_ns) - 1), np.clip(i, 0, len(t_ns) - 1)
    gap_bad = inside & ((stamps - t_ns[lo] > tolerance_ns) | (t_ns[hi] - stamps > tolerance_ns))
    # numpy.interp: linear inside, the end reading outside, the reading itself at its stamp; stamps relative
    # to the first reading so float64 keeps them to the nanosecond
    x, xp = (stamps - t_ns[0]).astype(float), (t_ns - t_ns[0]).astype(float)
    out = np.column_stack([np.interp(x, xp, q[:, j]) for j in range(q.shape[1])])
    out[span_bad | gap_bad] = np.nan
    reasons: list[str | None] = [DROP_JOINT_SPAN if s else DROP_JOINT_GAP if g else None
                                 for s, g in zip(span_bad, gap_bad)]
    return out, reasons


def _raw_pixels(msg, channels: int, dtype: str, topic: str) -> np.ndarray:
    """The (h, w[, c]) pixel array of a sensor_msgs/Image, honouring ``step`` and ``is_bigendian``."""
    h, w, step = int(msg.height), int(msg.width), int(msg.step)
    item = np.dtype(dtype).itemsize
    data = np.asarray(msg.data, dtype=np.uint8)
    if step < w * channels * item or data.size < h * step:
        raise InputError(f"{topic}: image data ({data.size} bytes, step {step}) is too short for {w}x{h} "
                         f"{msg.encoding}")
    rows = data[:h * step].reshape(h, step)[:, :w * channels * item]
    order = ">" if msg.is_bigendian and item > 1 else "<"
    pixels = np.ascontiguousarray(rows).view(np.dtype(dtype).newbyteorder(order)).astype(dtype)
    return pixels.reshape(h, w, channels) if channels > 1 else pixels.reshape(h, w)


def color_image(msg, msgtype: str, topic: str) -> np.ndarray:
    """An 8-bit image ready for cv2.imwrite (BGR or grey) from an Image or CompressedImage message."""
    if msgtype == COMPRESSED:
        data = np.asarray(msg.data, dtype=np.uint8)
        image = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
        if image is None or image.dtype != np.uint8:
            raise InputError(f"{topic}: cannot decode the compressed image ({msg.format}) as 8-bit colour")
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR) if image.ndim == 3 and image.shape[2] == 4 else image
    encoding = str(msg.encoding)
    if encoding not in COLOR_ENCODINGS:
        raise InputError(f"{topic}: colour encoding '{encoding}' is not supported ({', '.join(COLOR_ENCODINGS)})")
    channels = {"mono8": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}[encoding]
    pixels = _raw_pixels(msg, channels, "uint8", topic)
    convert = {"rgb8": cv2.COLOR_RGB2BGR, "rgba8": cv2.COLOR_RGBA2BGR, "bgra8": cv2.COLOR_BGRA2BGR}
    return cv2.cvtColor(pixels, convert[encoding]) if encoding in convert else pixels


def depth_image_mm(msg, msgtype: str, topic: str) -> np.ndarray:
    """16-bit depth in mm, 0 = no reading: 16UC1 as is, 32FC1 metres rounded (NaN, inf, <= 0, too far: 0)."""
    encoding = str(getattr(msg, "encoding", getattr(msg, "format", "")))
    if msgtype != IMAGE or encoding not in DEPTH_ENCODINGS:
        raise InputError(f"{topic}: depth must be a sensor_msgs/Image in {' or '.join(DEPTH_ENCODINGS)}, "
                         f"got {msgtype} '{encoding}'")
    if encoding == "16UC1":
        return _raw_pixels(msg, 1, "uint16", topic)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN and inf are "no reading"
        metres = _raw_pixels(msg, 1, "float32", topic).astype(np.float64)
        mm = np.rint(np.where(np.isfinite(metres), metres, 0.0) / DEPTH_UNIT_M)
    return np.where((mm > 0) & (mm <= np.iinfo(np.uint16).max), mm, 0).astype(np.uint16)


def _write_joints_csv(path: Path, stamps_ns: np.ndarray, q: np.ndarray) -> None:
    header = "frame,stamp," + ",".join(f"q{j}" for j in range(q.shape[1]))
    lines = [header]
    for i, (t, row) in enumerate(zip(stamps_ns, q)):
        t = int(t)
        stamp = f"{'-' if t < 0 else ''}{abs(t) // 1_000_000_000}.{abs(t) % 1_000_000_000:09d}"
        lines.append(f"{i},{stamp}," + ",".join(repr(float(v)) for v in row))
    path.write_text("\n".join(lines) + "\n")
