"""`armsight import-bag` through the CLI: a good run, and every bad input giving one line, exit 2, no output."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from armsight.cli.main import app
from armsight.labeler.session import load_session
from tests.conftest import assert_clean_failure
from tests.labeler.test_rosbag import BagSpec, bag_path, write_bag

runner = CliRunner()


def run_import(bag: Path, out: Path, *extra: str):
    if "--robot" not in extra:
        extra = (*extra, "--robot", "ur5")
    return runner.invoke(app, ["import-bag", str(bag), "--out", str(out), *extra])


def test_import_bag_writes_a_session_and_reports_topics(tmp_path):
    spec = BagSpec(kind="sqlite3", color="rgb8", depth="16UC1", joint_gap_s=(0.175, 0.335))
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "session"
    result = run_import(bag, out, "--robot", "ur5", "--tolerance-s", "0.05")
    assert result.exit_code == 0, result.output
    for text in ("colour  /camera/color/image_raw (rgb8, 5 messages)",
                 "depth   /camera/aligned_depth/image_raw (16UC1, 5 messages)",
                 "camera  /camera/color/camera_info", f"joints  /joint_states ({len(spec.joint_stamps_ns)} messages)",
                 "wrote 3 frames", "2 dropped: 2 no joint reading within tolerance"):
        assert text in result.output, result.output
    assert len(load_session(out).frames) == 3
    # an existing output is refused, then replaced with --overwrite
    refused = run_import(bag, out)
    assert refused.exit_code == 2 and "--overwrite" in refused.output
    assert run_import(bag, out, "--overwrite", "--tolerance-s", "0.2").exit_code == 0
    assert len(load_session(out).frames) == 5


def test_topics_named_by_option(tmp_path):
    spec = BagSpec(kind="ros1", depth=None, n_images=2, second_color_topic=True)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    line = assert_clean_failure(run_import(bag, out), out, "several colour image topics", "/camera/ir/image_raw",
                                "--color-topic")
    assert str(bag) in line
    assert_clean_failure(run_import(bag, out, "--color-topic", "/nope"), out, "--color-topic /nope is not in the bag",
                         "/joint_states (sensor_msgs/msg/JointState)")
    assert_clean_failure(run_import(bag, out, "--joints-topic", "/camera/ir/image_raw",
                                    "--color-topic", "/camera/ir/image_raw"), out,
                         "expected sensor_msgs/msg/JointState")
    result = run_import(bag, out, "--color-topic", "/camera/color/image_raw", "--info-topic",
                        "/camera/color/camera_info", "--joints-topic", "/joint_states")
    assert result.exit_code == 0, result.output
    assert "depth   none (colour only)" in result.output


def test_unknown_robot(tmp_path):
    out = tmp_path / "s"
    assert_clean_failure(run_import(tmp_path / "whatever.bag", out, "--robot", "ur7"), out, "unknown robot 'ur7'",
                         "ur3", "ur5", "ur10", "iiwa", "panda")


@pytest.mark.parametrize("value", ["0", "-0.1", "nan"])
def test_bad_tolerance(tmp_path, value):
    spec = BagSpec(kind="ros1", n_images=1)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out, "--tolerance-s", value), out, "--tolerance-s", "positive")


@pytest.mark.parametrize("kind", ["ros1", "mcap"])
def test_bag_without_image_topic(tmp_path, kind):
    spec = BagSpec(kind=kind, color=None, depth=None)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out), out, str(bag), "no colour image topic", "/joint_states")


def test_bag_with_only_depth_images(tmp_path):
    spec = BagSpec(kind="sqlite3", color=None, depth="32FC1")
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out), out, "no colour image topic",
                         "/camera/aligned_depth/image_raw (32FC1)")


@pytest.mark.parametrize("kind", ["ros1", "sqlite3"])
def test_bag_without_joint_topic(tmp_path, kind):
    spec = BagSpec(kind=kind, joints=False)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out), out, str(bag), "no sensor_msgs/JointState topic")


def test_joint_names_not_matching_the_robot(tmp_path):
    spec = BagSpec(kind="ros1", names=("shoulder_pan_joint", "shoulder_lift_joint", "elbow", "wrist_1_joint",
                                       "wrist_2_joint", "wrist_3_joint"))
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out), out, str(bag), "do not match ur5", "missing elbow_joint",
                         "the topic has elbow,")
    assert_clean_failure(run_import(bag, out, "--robot", "panda"), out, "do not match panda",
                         "missing panda_joint1, panda_joint2")


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_truncated_bag(tmp_path, kind):
    spec = BagSpec(kind=kind)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    storage = bag if kind == "ros1" else next(p for p in bag.iterdir() if p.suffix in (".db3", ".mcap"))
    data = storage.read_bytes()
    storage.write_bytes(data[: len(data) * 2 // 3])
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out), out, str(bag), "truncated or corrupt")


def test_not_a_bag(tmp_path):
    out = tmp_path / "s"
    text = tmp_path / "notes.txt"
    text.write_text("hello\n")
    assert_clean_failure(run_import(text, out), out, str(text), "not a ROS bag")
    fake = tmp_path / "fake.bag"
    fake.write_text("hello\n")
    assert_clean_failure(run_import(fake, out), out, str(fake), "not a ROS1 bag")
    folder = tmp_path / "folder"
    folder.mkdir()
    assert_clean_failure(run_import(folder, out), out, str(folder), "metadata.yaml")
    assert_clean_failure(run_import(tmp_path / "missing.bag", out), out, "missing.bag", "bag not found")


def test_output_must_not_replace_the_bag(tmp_path):
    spec = BagSpec(kind="sqlite3", n_images=1)
    bag = write_bag(bag_path(tmp_path, spec), spec)
    for out in (bag, tmp_path):
        result = run_import(bag, out, "--overwrite")
        assert result.exit_code == 2 and "would replace the bag" in result.output, result.output
    assert (bag / "metadata.yaml").is_file()


def test_rectified_topic_is_noted_and_raw_overrides(tmp_path):
    spec = BagSpec(kind="ros1", depth=None, n_images=2, color_topic="/camera/color/image_rect_color")
    bag = write_bag(bag_path(tmp_path, spec), spec)
    out = tmp_path / "s"
    assert_clean_failure(run_import(bag, out), out, str(bag), "/camera/color/camera_info", "projection matrix P",
                         "--raw")                                    # P is all zero in this bag
    result = run_import(bag, out, "--raw")
    assert result.exit_code == 0 and "camera  /camera/color/camera_info (K and D)" in result.output, result.output
    spec = BagSpec(kind="ros1", depth=None, n_images=2, color_topic="/camera/color/image_rect_color",
                   P=(58.0, 0.0, 30.5, 0.0, 0.0, 59.0, 22.75, 0.0, 0.0, 0.0, 1.0, 0.0))
    (tmp_path / "p").mkdir()
    bag = write_bag(bag_path(tmp_path / "p", spec), spec)
    result = run_import(bag, out, "--overwrite")
    assert result.exit_code == 0, result.output
    assert "note: /camera/color/image_rect_color is taken as rectified: intrinsics from P" in result.output
    assert load_session(out, need_depth=False).camera.fx == 58.0
