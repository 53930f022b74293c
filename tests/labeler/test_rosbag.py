"""`labeler.rosbag.import_bag` on small bags written with rosbags' own writers (ROS1, ROS2 sqlite3 and mcap).

Each bag holds colour (and depth) images at 10 Hz with known pixel patterns, a CameraInfo and JointState at
100 Hz following a known trajectory, in a shuffled name order with an extra joint; the session that comes
out is compared with what was written.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import pytest

from armsight.labeler.errors import InputError
from armsight.labeler.robots import robot_spec
from armsight.labeler.rosbag import (
    DROP_JOINT_GAP,
    DROP_JOINT_SPAN,
    DROP_NO_DEPTH,
    import_bag,
    interpolate_joints,
    pair_nearest,
)
from armsight.labeler.session import load_session, read_depth, read_rgb

W, H = 64, 48
T0_NS = 1_700_000_000_123_456_789  # an epoch-sized start: stamps must survive as integers
UR5_JOINTS = robot_spec("ur5").joints


def q_true(t_s: np.ndarray) -> np.ndarray:
    """The analytic trajectory (rad) of the 6 UR joints at times ``t_s`` (s after T0), shape (n, 6)."""
    t = np.atleast_1d(np.asarray(t_s, dtype=float))[:, None]
    j = np.arange(6)[None, :]
    return 0.3 * j - 0.7 + 0.4 * np.sin(2.0 * t * (j + 1) + 0.5 * j)


def rgb_pattern(k: int) -> np.ndarray:
    """Frame ``k``'s colour image, RGB uint8 (H, W, 3)."""
    y, x = np.mgrid[0:H, 0:W]
    return np.stack([(4 * x + 10 * k) % 256, (5 * y) % 256, (x + y + 30 * k) % 256], axis=-1).astype(np.uint8)


def depth_mm_pattern(k: int) -> np.ndarray:
    """Frame ``k``'s depth in mm, uint16 (H, W)."""
    y, x = np.mgrid[0:H, 0:W]
    return (500 + x + 2 * y + 10 * k).astype(np.uint16)


@dataclass
class BagSpec:
    """What a test bag holds; the truth the importer's output is compared with."""

    kind: str = "ros1"                      # ros1 | sqlite3 | mcap
    color: str | None = "bgr8"              # rgb8 bgr8 rgba8 bgra8 mono8 png (CompressedImage), None: no topic
    depth: str | None = "32FC1"             # 16UC1 | 32FC1 | None
    joints: bool = True
    n_images: int = 5
    image_offset_s: float = 0.0137          # first image after T0; joints run at 100 Hz from T0 - 0.05 s
    depth_offset_s: float = 0.002
    joint_gap_s: tuple[float, float] | None = None   # no joint readings in this window (s after T0)
    joint_span_s: tuple[float, float] = (-0.05, 0.5)
    names: tuple[str, ...] = ("wrist_2_joint", "elbow_joint", "gripper_joint", "shoulder_pan_joint",
                              "wrist_3_joint", "shoulder_lift_joint", "wrist_1_joint")
    distortion_model: str = "plumb_bob"
    D: tuple[float, ...] = (0.1, -0.05, 0.001, 0.002, 0.01)
    P: tuple[float, ...] = (0.0,) * 12      # CameraInfo's projection matrix (row-major 3x4)
    color_topic: str = "/camera/color/image_raw"
    zero_image_stamps: bool = False
    second_color_topic: bool = False
    latency_ns: int = 3_000_000             # receive time = header stamp + latency (header stamps must win)
    image_stamps_ns: list[int] = field(default_factory=list)
    joint_stamps_ns: list[int] = field(default_factory=list)


def image_stamp_ns(spec: BagSpec, k: int) -> int:
    return T0_NS + round((spec.image_offset_s + 0.1 * k) * 1e9)


def write_bag(path: Path, spec: BagSpec) -> Path:
    """Write the bag ``spec`` describes at ``path`` (a .bag file for ROS1, a folder for ROS2)."""
    from rosbags.typesys import Stores, get_typestore

    ros1 = spec.kind == "ros1"
    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def header(ns: int, frame_id: str = "camera"):
        stamp = Time(sec=ns // 10**9, nanosec=ns % 10**9)
        return Header(seq=0, stamp=stamp, frame_id=frame_id) if ros1 else Header(stamp=stamp, frame_id=frame_id)

    def image(ns: int, encoding: str, pixels: np.ndarray):
        step = pixels.strides[0]
        return T["sensor_msgs/msg/Image"](header=header(ns), height=H, width=W, encoding=encoding,
                                          is_bigendian=0, step=step,
                                          data=np.frombuffer(pixels.tobytes(), dtype=np.uint8))

    def color_msg(ns: int, k: int):
        rgb = rgb_pattern(k)
        enc = spec.color
        if enc == "png":
            ok, buf = cv2.imencode(".png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
            return T["sensor_msgs/msg/CompressedImage"](header=header(ns), format="rgb8; png compressed bgr8",
                                                        data=buf.ravel())
        pixels = {"rgb8": rgb, "bgr8": rgb[..., ::-1], "mono8": rgb[..., 0],
                  "rgba8": np.dstack([rgb, np.full((H, W), 7, np.uint8)]),
                  "bgra8": np.dstack([rgb[..., ::-1], np.full((H, W), 7, np.uint8)])}[enc]
        return image(ns, enc, np.ascontiguousarray(pixels))

    def depth_msg(ns: int, k: int):
        mm = depth_mm_pattern(k)
        if spec.depth == "16UC1":
            return image(ns, "16UC1", mm)
        metres = (mm.astype(np.float64) / 1000.0).astype(np.float32)
        metres[0, 0], metres[0, 1], metres[0, 2], metres[0, 3] = np.nan, np.inf, -1.0, 0.0
        return image(ns, "32FC1", metres)

    if ros1:
        info_cls = T["sensor_msgs/msg/CameraInfo"]
        info = info_cls(header=header(T0_NS), height=H, width=W, distortion_model=spec.distortion_model,
                        D=np.array(spec.D, dtype=float), K=np.array([60.0, 0, 31.5, 0, 61.0, 23.25, 0, 0, 1]),
                        R=np.eye(3).ravel(), P=np.array(spec.P, dtype=float), binning_x=0, binning_y=0,
                        roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                                  do_rectify=False))
    else:
        info = T["sensor_msgs/msg/CameraInfo"](
            header=header(T0_NS), height=H, width=W, distortion_model=spec.distortion_model,
            d=np.array(spec.D, dtype=float), k=np.array([60.0, 0, 31.5, 0, 61.0, 23.25, 0, 0, 1]),
            r=np.eye(3).ravel(), p=np.array(spec.P, dtype=float), binning_x=0, binning_y=0,
            roi=T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0,
                                                      do_rectify=False))

    messages = []  # (receive ns, topic, msgtype, msg)
    msgtype_color = "sensor_msgs/msg/CompressedImage" if spec.color == "png" else "sensor_msgs/msg/Image"
    spec.image_stamps_ns = []
    for k in range(spec.n_images):
        ns = image_stamp_ns(spec, k)
        spec.image_stamps_ns.append(ns)
        stamp = 0 if spec.zero_image_stamps else ns
        if spec.color:
            messages.append((ns + spec.latency_ns, spec.color_topic, msgtype_color, color_msg(stamp, k)))
            if spec.second_color_topic:
                messages.append((ns + spec.latency_ns, "/camera/ir/image_raw", msgtype_color, color_msg(stamp, k)))
        if spec.depth:
            dns = ns + round(spec.depth_offset_s * 1e9)
            messages.append((dns + spec.latency_ns, "/camera/aligned_depth/image_raw", "sensor_msgs/msg/Image",
                             depth_msg(0 if spec.zero_image_stamps else dns, k)))
    messages.append((T0_NS, "/camera/color/camera_info", "sensor_msgs/msg/CameraInfo", info))
    spec.joint_stamps_ns = []
    if spec.joints:
        order = [UR5_JOINTS.index(n) if n in UR5_JOINTS else -1 for n in spec.names]
        i0, i1 = round(spec.joint_span_s[0] * 100), round(spec.joint_span_s[1] * 100)
        for i in range(i0, i1 + 1):
            t_s = i * 0.01
            if spec.joint_gap_s and spec.joint_gap_s[0] < t_s < spec.joint_gap_s[1]:
                continue
            ns = T0_NS + i * 10_000_000
            spec.joint_stamps_ns.append(ns)
            q = q_true(np.array([t_s]))[0]
            pos = np.array([q[o] if o >= 0 else 0.01 * i for o in order])
            msg = T["sensor_msgs/msg/JointState"](header=header(ns, ""), name=list(spec.names), position=pos,
                                                  velocity=np.zeros(0), effort=np.zeros(0))
            messages.append((ns + spec.latency_ns, "/joint_states", "sensor_msgs/msg/JointState", msg))
    messages.sort(key=lambda m: m[0])

    if ros1:
        from rosbags.rosbag1 import Writer

        writer, serialize = Writer(path), ts.serialize_ros1
    else:
        from rosbags.rosbag2 import StoragePlugin, Writer

        plugin = StoragePlugin.MCAP if spec.kind == "mcap" else StoragePlugin.SQLITE3
        writer, serialize = Writer(path, version=9, storage_plugin=plugin), ts.serialize_cdr
    with writer:
        conns = {}
        for _, topic, msgtype, _ in messages:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=ts)
        for recv, topic, msgtype, msg in messages:
            writer.write(conns[topic], recv, serialize(msg, msgtype))
    return path


def bag_path(tmp_path: Path, spec: BagSpec) -> Path:
    return tmp_path / ("rec.bag" if spec.kind == "ros1" else "rec")


def expected_joints(spec: BagSpec, stamp_ns: int) -> np.ndarray:
    """Linear interpolation between the written joint samples bracketing ``stamp_ns`` (exact integer times)."""
    ts = spec.joint_stamps_ns
    i = max(j for j, t in enumerate(ts) if t <= stamp_ns)
    t0, t1 = ts[i], ts[i + 1]
    w = (stamp_ns - t0) / (t1 - t0)
    q0, q1 = q_true(np.array([(t0 - T0_NS) / 1e9, (t1 - T0_NS) / 1e9]))
    return (1 - w) * q0 + w * q1


def read_csv(session: Path) -> tuple[list[str], list[list[str]]]:
    rows = list(csv.reader((session / "joints.csv").read_text().splitlines()))
    return rows[0], rows[1:]


def stamp_ns_from_csv(text: str) -> int:
    sec, frac = text.split(".")
    return int(sec) * 10**9 + int(frac.ljust(9, "0"))


@pytest.mark.parametrize("kind,color,depth", [("ros1", "bgr8", "32FC1"), ("sqlite3", "rgb8", "16UC1"),
                                              ("mcap", "rgba8", "16UC1")])
def test_import_writes_the_recorded_session(tmp_path, kind, color, depth):
    spec = BagSpec(kind=kind, color=color, depth=depth,
                   D=(0.1, -0.05, 0.001, 0.002, 0.01) if kind == "ros1" else (0.1, -0.05, 0.001, 0.002, 0.01,
                                                                               0.0, 0.0, 0.0),
                   distortion_model="plumb_bob" if kind == "ros1" else "rational_polynomial")
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "session"
    seen = []
    stats = import_bag(bag, out, "ur5", progress=lambda d, t: seen.append((d, t)))

    assert stats.frames == 5 and stats.dropped == {}
    assert stats.topics.color == "/camera/color/image_raw" and stats.topics.color_encoding == color
    assert stats.topics.depth == "/camera/aligned_depth/image_raw" and stats.topics.depth_encoding == depth
    assert (stats.topics.info, stats.topics.joints) == ("/camera/color/camera_info", "/joint_states")
    assert stats.joint_messages == len(spec.joint_stamps_ns) and seen and seen[-1][0] == seen[-1][1]

    session = load_session(out)
    cam = session.camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (W, H, 60.0, 61.0, 31.5, 23.25)
    assert cam.distortion == (0.1, -0.05, 0.001, 0.002, 0.01)
    assert session.robot.name == "ur5" and session.depth_unit_m == 0.001 and not session.bad_frames
    assert [f.index for f in session.frames] == list(range(5))
    header, rows = read_csv(out)
    assert header == ["frame", "stamp"] + [f"q{j}" for j in range(6)]
    for k, (frame, row) in enumerate(zip(session.frames, rows)):
        assert stamp_ns_from_csv(row[1]) == spec.image_stamps_ns[k]      # header stamp, not receive time
        np.testing.assert_allclose(frame.q, expected_joints(spec, spec.image_stamps_ns[k]), rtol=0, atol=1e-9)
        assert np.array_equal(read_rgb(frame.rgb, cam), rgb_pattern(k))
        mm = (read_depth(frame.depth, cam, 0.001) * 1000).round()
        want = depth_mm_pattern(k).astype(float)
        if depth == "32FC1":
            want[0, :4] = 0                                             # NaN, inf, negative, zero -> no reading
        assert np.array_equal(mm, want)
    # the nearest sample is not the answer: interpolation moved the values
    assert np.abs(session.frames[0].q - q_true(np.array([0.01]))[0]).max() > 1e-4


def test_colour_only_compressed_bag_and_zero_header_stamps(tmp_path):
    spec = BagSpec(kind="mcap", color="png", depth=None, zero_image_stamps=True, latency_ns=0)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    stats = import_bag(bag, tmp_path / "s", "ur5")
    assert stats.frames == 5 and stats.topics.depth is None
    session = load_session(tmp_path / "s", need_depth=False)
    assert not (tmp_path / "s" / "depth").exists()
    for k, frame in enumerate(session.frames):
        assert frame.depth is None
        assert np.array_equal(read_rgb(frame.rgb, session.camera), rgb_pattern(k))
        # zero header stamps fall back to the receive time (here equal to the intended stamp)
        np.testing.assert_allclose(frame.q, expected_joints(spec, spec.image_stamps_ns[k]), rtol=0, atol=1e-9)


def test_mono8_and_bgra8_colour(tmp_path):
    for enc in ("mono8", "bgra8"):
        spec = BagSpec(kind="sqlite3", color=enc, depth=None, n_images=2)
        bag = write_bag(tmp_path / f"b{enc}", spec)
        import_bag(bag, tmp_path / enc, "ur5")
        session = load_session(tmp_path / enc, need_depth=False)
        got = read_rgb(session.frames[1].rgb, session.camera)
        want = rgb_pattern(1)
        if enc == "mono8":
            want = np.repeat(want[..., :1], 3, axis=-1)
        assert np.array_equal(got, want)


def test_joint_gap_drops_and_counts_frames(tmp_path):
    # readings missing between 0.17 s and 0.34 s: frames at 0.2137 s and 0.3137 s have no reading within
    # 0.05 s on one side; the last frame (0.4137 s) lies beyond the joint span (ends 0.35 s) by > 0.05 s.
    spec = BagSpec(kind="ros1", joint_gap_s=(0.175, 0.335), joint_span_s=(-0.05, 0.35))
    bag = write_bag(bag_path(tmp_path, spec), spec)
    stats = import_bag(bag, tmp_path / "s", "ur5", tolerance_s=0.05)
    assert stats.frames == 2 and stats.dropped == {DROP_JOINT_GAP: 2, DROP_JOINT_SPAN: 1}
    session = load_session(tmp_path / "s")
    _, rows = read_csv(tmp_path / "s")
    kept = [0, 1]
    for frame, row, k in zip(session.frames, rows, kept):
        assert stamp_ns_from_csv(row[1]) == spec.image_stamps_ns[k]
        assert np.array_equal(read_rgb(frame.rgb, session.camera), rgb_pattern(k))
        assert np.array_equal((read_depth(frame.depth, session.camera, 0.001)[1:] * 1000).round(),
                              depth_mm_pattern(k)[1:].astype(float))
    # a wider tolerance bridges the gap (but not the 0.0637 s past the end)
    stats = import_bag(bag, tmp_path / "s", "ur5", tolerance_s=0.15, overwrite=True)
    assert stats.frames == 5 and stats.dropped == {}
    last = load_session(tmp_path / "s").frames[-1]
    np.testing.assert_allclose(last.q, q_true(np.array([0.35]))[0], rtol=0, atol=1e-12)  # the end reading


def test_depth_pairing_tolerance(tmp_path):
    spec = BagSpec(kind="sqlite3", depth="16UC1", depth_offset_s=0.03, n_images=3)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    with pytest.raises(InputError, match=f"no frame left to write \\(3 {DROP_NO_DEPTH}"):
        import_bag(bag, tmp_path / "s", "ur5", tolerance_s=0.02)
    assert not (tmp_path / "s").exists()
    stats = import_bag(bag, tmp_path / "s", "ur5", tolerance_s=0.035)
    assert stats.frames == 3 and stats.dropped == {}


def test_interpolate_joints_rules():
    t = np.array([0, 10, 20, 100], dtype=np.int64)
    q = np.array([[0.0], [1.0], [3.0], [4.0]])
    got, why = interpolate_joints(t, q, np.array([-5, -20, 5, 10, 15, 50, 105, 200]), tolerance_ns=10)
    assert why == [None, DROP_JOINT_SPAN, None, None, None, DROP_JOINT_GAP, None, DROP_JOINT_SPAN]
    np.testing.assert_allclose(got[[0, 2, 3, 4, 6], 0], [0.0, 0.5, 1.0, 2.0, 4.0])


def test_pair_nearest_is_one_to_one():
    pairs = pair_nearest(np.array([0, 10, 11, 30]), np.array([1, 12, 50]), tolerance_ns=5)
    assert pairs.tolist() == [0, -1, 1, -1]


def test_rational_polynomial_with_higher_terms_is_refused(tmp_path):
    spec = BagSpec(kind="sqlite3", depth=None, n_images=2, distortion_model="rational_polynomial",
                   D=(0.1, -0.05, 0.0, 0.0, 0.01, 0.002, 0.0, 0.0))
    bag = write_bag(bag_path(tmp_path, spec), spec)
    with pytest.raises(InputError, match="beyond k1 k2 p1 p2 k3"):
        import_bag(bag, tmp_path / "s", "ur5")
    assert not (tmp_path / "s").exists()


def test_two_colour_topics_need_an_option(tmp_path):
    spec = BagSpec(kind="ros1", depth=None, n_images=2, second_color_topic=True)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    with pytest.raises(InputError, match="color_topic"):
        import_bag(bag, tmp_path / "s", "ur5")
    stats = import_bag(bag, tmp_path / "s", "ur5", color_topic="/camera/ir/image_raw")
    assert stats.topics.color == "/camera/ir/image_raw" and stats.frames == 2


P_RECT = (58.0, 0.0, 30.5, 0.0, 0.0, 59.0, 22.75, 0.0, 0.0, 0.0, 1.0, 0.0)   # differs from K on purpose


@pytest.mark.parametrize("kind,topic", [("ros1", "/camera/color/image_rect_color"),
                                        ("sqlite3", "/camera/color/image_rect")])
def test_rectified_topic_takes_p_and_no_distortion(tmp_path, kind, topic):
    spec = BagSpec(kind=kind, depth=None, n_images=2, color_topic=topic, P=P_RECT)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    stats = import_bag(bag, tmp_path / "s", "ur5")
    cam = load_session(tmp_path / "s", need_depth=False).camera
    assert (cam.width, cam.height, cam.fx, cam.fy, cam.cx, cam.cy) == (W, H, 58.0, 59.0, 30.5, 22.75)
    assert cam.distortion == (0.0,) * 5
    assert stats.rectified and len(stats.notes) == 1 and topic in stats.notes[0] and "P" in stats.notes[0]
    assert json.loads((tmp_path / "s" / "session.json").read_text())["import_bag"]["rectified"] is True


def test_raw_topic_keeps_k_and_d(tmp_path):
    spec = BagSpec(kind="mcap", depth=None, n_images=2, P=P_RECT)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    import_bag(bag, tmp_path / "s", "ur5")
    cam = load_session(tmp_path / "s", need_depth=False).camera
    assert (cam.fx, cam.fy, cam.cx, cam.cy) == (60.0, 61.0, 31.5, 23.25) and cam.distortion == spec.D


def test_rectified_option_overrides_the_topic_name(tmp_path):
    spec = BagSpec(kind="mcap", depth=None, n_images=2, P=P_RECT)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    stats = import_bag(bag, tmp_path / "s", "ur5")
    assert not stats.rectified and stats.notes == []
    stats = import_bag(bag, tmp_path / "r", "ur5", rectified=True)         # raw-named images taken as rectified
    assert stats.rectified and load_session(tmp_path / "r", need_depth=False).camera.fx == 58.0


def test_rectified_topic_without_p_is_refused(tmp_path):
    spec = BagSpec(kind="ros1", depth=None, n_images=2, color_topic="/camera/color/image_rect_color/compressed",
                   color="png")
    bag = write_bag(bag_path(tmp_path, spec), spec)
    with pytest.raises(InputError, match="camera info on /camera/color/camera_info has no projection matrix P"):
        import_bag(bag, tmp_path / "s", "ur5")
    assert not (tmp_path / "s").exists()
    stats = import_bag(bag, tmp_path / "s", "ur5", rectified=False)            # --raw: K and D
    assert stats.frames == 2 and load_session(tmp_path / "s", need_depth=False).camera.distortion == spec.D
