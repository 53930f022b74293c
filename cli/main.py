"""The ``armsight`` typer app: one small function per command; the work happens in labeler/estimator."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from labeler.errors import InputError

from .app import _fail, _progress, app, console, handles_input_errors, out_console  # noqa: F401


def _robot_override(robot: Optional[str], urdf: Optional[Path], package_dir: Optional[list[Path]],
                    flange: Optional[str]):
    from labeler.robots import robot_spec, user_robot_spec

    if urdf is not None:
        return user_robot_spec(urdf, package_dir, flange, robot)
    return robot_spec(robot) if robot else None


@app.command()
@handles_input_errors
def label(
    sessions: list[Path] = typer.Argument(..., help="session folders (session.json, joints.csv, rgb/, depth/)"),
    calibration: list[Path] = typer.Option(..., "--calibration", "-c",
                                           help="calibration.json: once for all sessions, or once per session"),
    out: Path = typer.Option(..., "--out", "-o", help="dataset folder to write"),
    overwrite: bool = typer.Option(False, help="replace an existing output"),
    skip_bad_frames: bool = typer.Option(False, help="skip bad frames with a warning instead of stopping"),
    overlays: Optional[Path] = typer.Option(None, help="write label overlays (mask tint, joints) here"),
    occlusion_margin_m: float = typer.Option(0.03, help="measured depth this far in front of the rendered "
                                                        "robot counts as an occluder (m)"),
    mesh_set: str = typer.Option("visual", help="render 'visual' or 'collision' meshes"),
    backend: Optional[str] = typer.Option(None, help="OpenGL platform: egl (default) or osmesa"),
    workers: int = typer.Option(0, help="worker processes (0: one per core, up to 2)"),
    robot: Optional[str] = typer.Option(None, help="registry robot overriding session.json's"),
    urdf: Optional[Path] = typer.Option(None, help="user URDF overriding session.json's robot"),
    package_dir: Optional[list[Path]] = typer.Option(None, help="package dirs for --urdf meshes"),
    flange: Optional[str] = typer.Option(None, help="flange frame of --urdf"),
) -> None:
    """Label RGB-D sessions with a calibration into one training dataset (masks, joints, base, visibility)."""
    from labeler.calibration.result import load_calibration
    from labeler.labelling import LabelConfig, label_sessions

    if len(calibration) not in (1, len(sessions)):
        raise InputError(f"give --calibration once or once per session ({len(sessions)}), got {len(calibration)}")
    if mesh_set not in ("visual", "collision"):
        raise InputError(f"--mesh-set must be 'visual' or 'collision', got '{mesh_set}'")
    if occlusion_margin_m < 0:
        raise InputError("--occlusion-margin-m must be >= 0")
    calibs = [load_calibration(c).T_camera_base for c in calibration]
    if len(calibs) == 1:
        calibs = calibs * len(sessions)
    config = LabelConfig(occlusion_margin_m=occlusion_margin_m, mesh_set=mesh_set, backend=backend,
                         workers=workers, skip_bad_frames=skip_bad_frames, overlays=overlays)
    spec = _robot_override(robot, urdf, package_dir, flange)
    with _progress() as bar:
        task = bar.add_task("labelling", total=None)
        stats = label_sessions(sessions, calibs, out, config, overwrite=overwrite, robot=spec,
                               progress=lambda d, t: bar.update(task, completed=d, total=t))
    for msg in stats.skipped:
        typer.echo(f"warning: skipped {msg}", err=True)
    typer.echo(f"labelled {stats.frames} frames into {out} ({stats.frames_per_s:.1f} frames/s"
               + (f", {len(stats.skipped)} skipped" if stats.skipped else "") + ")")


@app.command()
@handles_input_errors
def export(
    dataset: Path = typer.Argument(..., help="labelled dataset folder"),
    format: str = typer.Option("coco", "--format", "-f", help="coco (one JSON file) or dream (a folder)"),
    out: Path = typer.Option(..., "--out", "-o", help="output file (coco) or folder (dream)"),
    overwrite: bool = typer.Option(False, help="replace an existing output"),
) -> None:
    """Export a dataset to COCO (RLE masks + keypoints) or DREAM/NDDS per-frame JSON."""
    from labeler.export import export_dataset

    path = export_dataset(dataset, format, out, overwrite=overwrite)
    typer.echo(f"wrote {path}")


@app.command()
@handles_input_errors
def simulate(
    out: Path = typer.Option(..., "--out", "-o", help="folder to write (session/, truth.json)"),
    robot: str = typer.Option("ur5", help="registry robot"),
    frames: int = typer.Option(40, help="frames to record"),
    seed: int = typer.Option(0, help="random seed (same seed, same files)"),
    overwrite: bool = typer.Option(False, help="replace an existing output"),
) -> None:
    """Write a synthetic RGB-D session of a robot with its truth (a first version: see README)."""
    from labeler.robots import robot_spec
    from labeler.simulate.recorder import SimulateConfig, simulate_session

    if frames <= 0:
        raise InputError(f"--frames must be a positive integer, got {frames}")
    if seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {seed}")
    robot_spec(robot)
    with _progress() as bar:
        task = bar.add_task(f"simulating {robot}", total=frames)
        simulate_session(SimulateConfig(robot, frames, seed), out, overwrite=overwrite,
                         progress=lambda d, t: bar.update(task, completed=d))
    typer.echo(f"wrote {out}/session and {out}/truth.json")


@app.command()
@handles_input_errors
def demo(
    out: Path = typer.Option(Path("out/demo"), "--out", "-o", help="folder for everything the demo writes"),
    robot: str = typer.Option("ur5", help="registry robot"),
    frames: int = typer.Option(40, help="frames to simulate"),
    seed: int = typer.Option(0, help="random seed"),
) -> None:
    """The main job on the built-in synthetic default: simulate -> label -> export -> check against truth."""
    from labeler.demo import run_demo

    with _progress() as bar:
        report = run_demo(out, robot=robot, frames=frames, seed=seed, progress_bar=bar)
    table = Table(title="armsight demo: labels vs simulation truth")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for k, v in report["figures"].items():
        table.add_row(k, f"{v:.4g}" if isinstance(v, float) else str(v))
    out_console.print(table)
    for stage, seconds in report["stage_seconds"].items():
        out_console.print(f"  {stage}: {seconds:.1f} s")
    out_console.print(f"report: {report['report_path']}")


@app.command("robots")
def robots_cmd() -> None:
    """List the registry's robots, their joints and frames."""
    from labeler.robots import registry_names, robot_spec

    for name in registry_names():
        s = robot_spec(name)
        typer.echo(f"{name:6s} {s.dof} joints  base={s.base_frame}  flange={s.flange_frame}  {s.description}")


def main() -> None:
    app()


# Commands registered by their own modules (one per capability).
from . import bag_cmd, calibrate_cmd, estimator_cmd  # noqa: E402,F401


if __name__ == "__main__":
    main()
