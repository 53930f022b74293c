"""``armsight simulate-corpus``: a training corpus of many short simulated recordings, as a dataset."""

from __future__ import annotations

import time
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from armsight.labeler.errors import InputError

from .app import (
    Backend,
    Engine,
    address_option,
    app,
    backend_option,
    choice_value,
    engine_option,
    engine_session,
    handles_input_errors,
    out_console,
    progress_display,
)


class Family(str, Enum):
    ur = "ur"
    iiwa = "iiwa"
    panda = "panda"


class CameraModel(str, Enum):
    """labeler.simulate.cameras.CAMERA_MODELS."""
    kinect_v2 = "kinect_v2"
    realsense_d435 = "realsense_d435"
    realsense_d455 = "realsense_d455"
    azure_kinect = "azure_kinect"
    random = "random"


@app.command("simulate-corpus")
@handles_input_errors
def simulate_corpus(
    out: Path = typer.Option(..., "--out", "-o", help="dataset folder to write"),
    family: Optional[Family] = typer.Option(None, help="robot family: ur (UR3/UR5/UR10 in turn), iiwa, panda",
                                            show_default="ur, unless --robot is given"),
    robot: Optional[list[str]] = typer.Option(None, help="registry robots instead of a family (repeatable)"),
    placements: int = typer.Option(300, help="recordings: each its own camera, pose, room, lights"),
    frames: int = typer.Option(10, help="frames per placement (independent arm configurations)"),
    seed: int = typer.Option(0, help="random seed (same seed, same dataset)"),
    camera: Optional[list[CameraModel]] = typer.Option(None, help="camera models to draw from (repeatable; "
                                                                  "random: random pinhole cameras)",
                                                       show_default="all"),
    max_side: int = typer.Option(640, help="longer image side (px); larger cameras are scaled down to it"),
    shadows: bool = typer.Option(True, help="shadow-casting key light"),
    workers: int = typer.Option(2, help="rendering processes (0: in this process; ray: the CPUs of a Ray "
                                        "instance started here)"),
    backend: Optional[Backend] = backend_option(),
    engine: Engine = engine_option(),
    address: Optional[str] = address_option(),
    contact_sheet: Optional[Path] = typer.Option(None, help="also write a PNG grid of 64 random frames here"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing output"),
) -> None:
    """Simulate a training corpus (labels from the simulation's truth) as a contract dataset."""
    from armsight.labeler.simulate.cameras import CAMERA_MODELS
    from armsight.labeler.simulate.corpus import FAMILIES, CorpusConfig, make_corpus

    if family is not None and robot:
        raise InputError("give --family or --robot, not both")
    robots = tuple(robot) if robot else FAMILIES[(family or Family.ur).value]
    if placements <= 0 or frames <= 0:
        raise InputError("--placements and --frames must be positive")
    if seed < 0:
        raise InputError(f"--seed must be a non-negative integer, got {seed}")
    if workers < 0:
        raise InputError("--workers must be >= 0")
    cameras = tuple(c.value for c in camera) if camera else CAMERA_MODELS
    if out.exists() and not overwrite:
        raise InputError(f"{out}: output exists; pass --overwrite to replace it")
    config = CorpusConfig(robots=robots, placements=placements, frames=frames, seed=seed, cameras=cameras,
                          max_side_px=max_side, shadows=shadows, workers=workers,
                          backend=choice_value(backend))
    t0 = time.perf_counter()
    with engine_session(engine, address, workers) as engine_cfg, progress_display(rate_unit="frames") as bar:
        task = bar.add_task(f"simulating corpus ({', '.join(robots)})", total=placements * frames)
        summary = make_corpus(config, out, overwrite=overwrite, engine=engine_cfg,
                              progress=lambda d, t: bar.update(task, completed=d, total=t))
    if summary["resumed"]:
        typer.echo(f"note: continued an earlier run: {summary['resumed']} of {placements} placements were done",
                   err=True)
    if summary["retried"]:
        typer.echo(f"note: {summary['retried']} task attempts died (their worker lost) and were run again",
                   err=True)
    if contact_sheet is not None:
        write_contact_sheet(out, contact_sheet)
    table = Table(title=f"armsight simulate-corpus: {out}")
    for col in ("placements", "frames", "robots", "camera models", "frames/s"):
        table.add_column(col, justify="right")
    table.add_row(str(summary["placements"]), str(summary["frames"]), ", ".join(summary["robots"]),
                  ", ".join(summary["camera_models"]), f"{summary['frames_per_s']:.1f}")
    out_console.print(table)
    typer.echo(f"wrote {out} ({summary['frames']} frames in {time.perf_counter() - t0:.1f} s)")


def write_contact_sheet(dataset: Path, png: Path, count: int = 64, seed: int = 0) -> None:
    """A PNG grid of ``count`` random frames of ``dataset`` (mask outlined, joints dotted)."""
    import cv2

    from armsight.labeler.contact_sheet import contact_sheet
    from armsight.labeler.dataset import atomic_file, write_image

    sheet = contact_sheet(dataset, count, seed)
    with atomic_file(png) as tmp:
        try:
            write_image(tmp, cv2.cvtColor(sheet, cv2.COLOR_RGB2BGR))
        except InputError as exc:                  # named after the sheet, not its temporary file
            raise InputError(exc.template, path=png) from None
