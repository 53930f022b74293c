"""`armsight locate-camera`: markerless hand-eye calibration (T_camera_base) from a recording."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from armsight.estimator.workflows.shipped_model import BASE_MODEL
from armsight.labeler.errors import InputError

from .app import app, handles_input_errors, out_console, progress_display


class Method(str, Enum):
    """estimator.recording_pose.METHODS."""
    hybrid = "hybrid"
    pnp = "pnp"
    rigid = "rigid"


def _warn(message: str) -> None:
    typer.echo(f"warning: {message}", err=True)


class _LazyBar:
    """A progress bar that appears with the first frame done, so bad input found before is one line alone."""

    def __init__(self, label: str):
        self.label, self.bar, self.task = label, None, None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            self.bar = progress_display()
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=total)
        self.bar.update(self.task, completed=done, total=total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


def _fmt3(values, digits: int = 1) -> str:
    return "-" if values is None else "  ".join(f"{v:.{digits}f}" for v in values)


@app.command("locate-camera")
@handles_input_errors
def locate_camera_cmd(
    session: Path = typer.Argument(..., help="a recording (session.json, joints.csv, rgb/) with the camera fixed"),
    model: Path = typer.Option(BASE_MODEL, "--model", help="keypoint-arch run folder or checkpoint",
                               show_default="the shipped UR3/UR5/UR10 model, calibration_data/models/base_ur.pt"),
    out: Path = typer.Option(Path("calibration.json"), "--out", "-o", help="calibration.json to write"),
    method: Method = typer.Option(Method.hybrid, help="hybrid: 2D keypoints and the network's depths fitted "
                                                      "together; pnp: robust reprojection fit; rigid: Kabsch on "
                                                      "the network's 3D keypoints"),
    refine: bool = typer.Option(True, help="the network's second stage on a full-resolution crop of the robot"),
    silhouette: bool = typer.Option(True, help="then align the robot rendered at FK(q) to the network's masks "
                                               "(mean IoU over up to 10 frames; kept only when it rises)"),
    full_resolution: bool = typer.Option(False, "--full-resolution",
                                         help="render the silhouette step at the camera's resolution, not half "
                                              "of it: about twice the time, closer on the held-out recordings "
                                              "(docs/benchmarks.md)"),
    overlays: Optional[Path] = typer.Option(None, help="folder for each frame with FK at the fitted pose and "
                                                       "the network's keypoints drawn"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing calibration.json (and "
                                                              "--overlays folder)"),
) -> None:
    """Markerless hand-eye calibration: one T_camera_base for all frames of a recording, from the keypoint
    network and the joint readings (no marker)."""
    from armsight.estimator.inference.locate_camera import locate_camera, write_calibration, write_overlays
    from armsight.estimator.inference.silhouette import UNKNOWN_NOTE, validation_note
    from armsight.labeler.transforms import rotvec_from_matrix

    for path in (out, overlays):
        if path is not None and path.exists() and not overwrite:
            raise InputError("output already exists (use --overwrite to replace it)", path=path)
    bar = _LazyBar("keypoints")
    try:
        pose, records = locate_camera(model, session, method.value, refine, warn=_warn, progress=bar,
                                      silhouette=silhouette, full_resolution=full_resolution)
    finally:
        bar.close()
    write_calibration(pose, out, overwrite=overwrite)
    if overlays is not None:
        write_overlays(pose, session, records, overlays, overwrite=overwrite)
    T = pose.T_camera_base
    table = Table(title=f"armsight locate-camera ({pose.method}, markerless)")
    table.add_column("figure")
    table.add_column("value")
    table.add_row("verdict", f"[bold]{pose.verdict}[/bold]")
    table.add_row("T_camera_base translation (m)", _fmt3(T[:3, 3], 4))
    table.add_row("T_camera_base rotation vector (rad)", _fmt3(rotvec_from_matrix(T[:3, :3]), 4))
    table.add_row("  std translation x y z (mm, camera)", _fmt3(pose.std_translation_mm))
    table.add_row("  std rotation x y z (deg, camera)", _fmt3(pose.std_rotation_deg, 2))
    table.add_row("reprojection median / RMS (px)",
                  f"{pose.reprojection_median_px:.2f} / {pose.reprojection_rms_px:.2f}")
    if pose.silhouette:
        sil = pose.silhouette
        table.add_row("silhouette: mask IoU before -> after", f"{sil['iou_before']:.3f} -> {sil['iou_after']:.3f}"
                      + ("" if sil["kept"] else " (not kept)"))
    table.add_row("frames used", f"{len(pose.frames_used)} of {pose.frames} ({pose.keypoints_used} keypoints)")
    table.add_row("frames rejected", "; ".join(f"{r['frame']}: {r['reason']}" for r in pose.frames_rejected)
                  or "none")
    out_console.print(table)
    if pose.silhouette:
        note = validation_note(pose.silhouette.get("validation"))
        typer.echo(f"how far off: {note}" if note else UNKNOWN_NOTE)
    typer.echo(f"wrote {out}" + (f" and overlays in {overlays}" if overlays else ""))
