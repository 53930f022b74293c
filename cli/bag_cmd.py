"""`armsight import-bag`: a ROS bag as a session (registered on cli.app.app)."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer

from .app import app, handles_input_errors, progress_display


@app.command("import-bag")
@handles_input_errors
def import_bag_cmd(
    bag: Path = typer.Argument(..., help="ROS1 .bag file or ROS2 bag folder (sqlite3 or mcap)"),
    out: Path = typer.Option(..., "--out", "-o", help="session folder to write"),
    robot: str = typer.Option(..., help="registry robot the bag recorded (ur3 ur5 ur10 iiwa panda): its joints "
                                        "are picked from the JointState by name, and session.json records it "
                                        "for the kinematics and meshes labelling uses. Required: a JointState "
                                        "carries joint names, not the robot model, and UR3, UR5 and UR10 share "
                                        "their joint names, so the readings cannot say which arm (link lengths) "
                                        "they came from"),
    color_topic: Optional[str] = typer.Option(None, help="colour sensor_msgs/Image or CompressedImage topic "
                                                         "(default: the one colour-encoded image topic)"),
    depth_topic: Optional[str] = typer.Option(None, help="depth sensor_msgs/Image topic, 16UC1 mm or 32FC1 m, "
                                                         "registered to colour (default: the one depth topic, "
                                                         "if any)"),
    info_topic: Optional[str] = typer.Option(None, help="sensor_msgs/CameraInfo topic of the colour camera"),
    joints_topic: Optional[str] = typer.Option(None, help="sensor_msgs/JointState topic"),
    tolerance_s: float = typer.Option(0.05, help="largest time (s) from a colour image to its depth image and "
                                                 "to the joint readings on either side of it"),
    rectified: Optional[bool] = typer.Option(None, "--rectified/--raw",
                                             help="colour images are rectified (intrinsics from CameraInfo's P, no "
                                                  "distortion) or raw (K and D)",
                                             show_default="rectified for an image_rect* topic, else raw"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing output"),
) -> None:
    """Import a ROS1/ROS2 bag (colour, depth, camera info, joint states) as a session folder."""
    from armsight.labeler.rosbag import import_bag

    with progress_display() as bar:
        task = bar.add_task("importing", total=None)
        stats = import_bag(bag, out, robot, color_topic=color_topic, depth_topic=depth_topic,
                           info_topic=info_topic, joints_topic=joints_topic, tolerance_s=tolerance_s,
                           overwrite=overwrite, progress=lambda d, t: bar.update(task, completed=d, total=t),
                           rectified=rectified)
    for note in stats.notes:
        typer.echo(f"note: {note}", err=True)
    t = stats.topics
    typer.echo(f"colour  {t.color} ({t.color_encoding}, {stats.color_messages} messages)")
    typer.echo(f"depth   {t.depth} ({t.depth_encoding}, {stats.depth_messages} messages)" if t.depth
               else "depth   none (colour only)")
    typer.echo(f"camera  {t.info} ({'P, rectified' if stats.rectified else 'K and D'})")
    typer.echo(f"joints  {t.joints} ({stats.joint_messages} messages"
               + (f", {stats.joint_messages_ignored} without all {robot} joints" if stats.joint_messages_ignored
                  else "") + ")")
    dropped = "; ".join(f"{n} {reason}" for reason, n in stats.dropped.items())
    typer.echo(f"wrote {stats.frames} frames to {out} ({stats.dropped_total} dropped"
               + (f": {dropped}" if dropped else "") + ")")
