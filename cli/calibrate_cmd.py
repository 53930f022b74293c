"""`armsight` commands for hand-eye calibration: calibrate, make-target, plan-poses, calibrate-check."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from armsight.labeler.errors import InputError

from .app import MOUNT_HELP, Mount, app, console, handles_input_errors, out_console, progress_display  # noqa: F401


class CaptureInputs(str, Enum):
    """labeler.calibration.calibrate.INPUTS."""
    auto = "auto"
    joints = "joints"
    poses = "poses"


class Paper(str, Enum):
    """labeler.calibration.targets.PAPERS_MM."""
    a4 = "a4"
    a3 = "a3"
    letter = "letter"


# a shipped target or a spec file: not a fixed choice, so a string (the metavar says what it takes)
MARKER_METAVAR = "<aruco|charuco|SPEC.json>"


def _fmt3(values, digits: int = 3) -> str:
    return "  ".join(f"{v:.{digits}f}" for v in values)


@app.command("calibrate")
@handles_input_errors
def calibrate(
    capture: Path = typer.Argument(..., help="calibration capture (session.json with 'marker', rgb/, and joints.csv "
                                             "or poses.csv)"),
    out: Path = typer.Option(Path("calibration.json"), "--out", "-o", help="calibration.json to write"),
    overlays: Optional[Path] = typer.Option(None, help="write each frame with detected and reprojected corners"),
    refine_intrinsics: bool = typer.Option(False, "--refine-intrinsics",
                                           help="also refine fx, fy, cx, cy (refused where the poses cannot "
                                                "constrain them)"),
    joint_noise_deg: float = typer.Option(0.0, help="treat joint readings as measurements with this sigma (deg)"),
    inputs: CaptureInputs = typer.Option(CaptureInputs.auto, help="joints: joints.csv and the robot model (forward "
                                         "kinematics); poses: poses.csv, the flange poses T_base_flange (no robot "
                                         "model needed); auto: joints where joints.csv exists"),
    pose_noise_deg: float = typer.Option(0.0, help="with poses: treat them as measurements with this rotation "
                                                   "sigma (deg, about each axis; needs --pose-noise-mm)"),
    pose_noise_mm: float = typer.Option(0.0, help="with poses: and this translation sigma (mm, along each axis)"),
    mount: Optional[Mount] = typer.Option(None, help=MOUNT_HELP, show_default="session.json's 'mount', else "
                                                                           "eye-to-hand"),
    target_mm: float = typer.Option(1.0, help="'good' needs each camera pose (T_camera_base, T_flange_camera) "
                                              "translation std <= this (mm)"),
    target_deg: float = typer.Option(0.1, help="'good' needs each camera pose rotation std <= this (deg)"),
    max_rms_px: float = typer.Option(2.0, help="fail if the final reprojection RMS exceeds this (px)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing calibration.json"),
) -> None:
    """Hand-eye calibration: a fixed camera's T_camera_base and T_flange_marker, or a hand camera's
    T_flange_camera and T_base_target (--mount eye-in-hand), with their uncertainty."""
    from armsight.labeler.calibration.calibrate import (
        CalibrateConfig,
        calibrate_capture,
        capture_mount,
        write_overlays,
    )
    from armsight.labeler.calibration.result import save_calibration

    if joint_noise_deg < 0:
        raise InputError(f"--joint-noise-deg must be >= 0, got {joint_noise_deg:g}")
    if target_mm <= 0 or target_deg <= 0 or max_rms_px <= 0:
        raise InputError("--target-mm, --target-deg and --max-rms-px must be positive")
    if out.exists() and not overwrite:
        raise InputError("output already exists (use --overwrite to replace it)", path=out)
    config = CalibrateConfig(refine_intrinsics=refine_intrinsics, joint_noise_deg=joint_noise_deg,
                             target_translation_mm=target_mm, target_rotation_deg=target_deg, max_rms_px=max_rms_px,
                             inputs=inputs.value, pose_noise_deg=pose_noise_deg, pose_noise_mm=pose_noise_mm,
                             mount=capture_mount(capture, mount.library if mount else None))
    with progress_display() as bar:
        task = bar.add_task("detecting", total=None)
        run = calibrate_capture(capture, config, progress=lambda d, t: bar.update(task, completed=d, total=t))
    if overlays is not None:
        write_overlays(run, overlays)
    save_calibration(out, run.calibration)
    _print_summary(run)
    typer.echo(f"wrote {out}" + (f" and overlays in {overlays}" if overlays else ""))


def _print_summary(run) -> None:
    from armsight.labeler.transforms import rotvec_from_matrix

    c = run.calibration
    ex = c.extra
    if c.mount == "eye_in_hand":
        name, X, axes = "T_flange_camera", c.T_flange_camera, "flange"
        target, Y, target_axes, target_std = "T_base_target", c.T_base_target, "base", "std_base_target"
    else:
        name, X, axes = "T_camera_base", c.T_camera_base, "camera"
        target, Y, target_axes, target_std = "T_flange_marker", c.T_flange_marker, "flange", "std_flange_marker"
    table = Table(title=f"armsight calibrate ({c.mount.replace('_', '-')})")
    table.add_column("figure")
    table.add_column("value")
    table.add_row("verdict", f"[bold]{ex['verdict']}[/bold]: {ex['advice']}")
    table.add_row(f"{name} translation (m)", _fmt3(X[:3, 3], 4))
    table.add_row(f"{name} rotation vector (rad)", _fmt3(rotvec_from_matrix(X[:3, :3]), 4))
    table.add_row(f"  std translation x y z (mm, {axes})", _fmt3(ex["std_translation_mm"]))
    table.add_row(f"  std rotation x y z (deg, {axes})", _fmt3(ex["std_rotation_deg"], 4))
    table.add_row(f"{target} translation (m)", _fmt3(Y[:3, 3], 4))
    table.add_row(f"  std translation x y z (mm, {target_axes})", _fmt3(ex[f"{target_std}_translation_mm"]))
    table.add_row("reprojection RMS (px)",
                  f"{ex['reprojection_rms_px']:.3f} (corner noise {ex['corner_sigma_px']:.3f})")
    worst = sorted(ex["frame_rms_px"].items(), key=lambda kv: -kv[1])[:3]
    table.add_row("worst frames (px)", ", ".join(f"{f}: {v:.2f}" for f, v in worst))
    table.add_row("frames used", str(ex["frames_used"]))
    reasons: dict[str, list[int]] = {}
    for r in ex["frames_rejected"]:
        reasons.setdefault(r["reason"].split(":")[0], []).append(r["frame"])
    table.add_row("frames rejected", "; ".join(f"{k}: {v}" for k, v in reasons.items()) or "none")
    table.add_row("start (closed form)", ex["start_method"])
    out_console.print(table)


@app.command("make-target")
@handles_input_errors
def make_target(
    marker: str = typer.Option("aruco", metavar=MARKER_METAVAR,
                               help="aruco or charuco (the shipped specs), or a spec JSON file"),
    out: Path = typer.Option(..., "--out", "-o", help="PDF to write (its spec goes to the same name .json)"),
    paper: Paper = typer.Option(Paper.a4, help="paper size"),
    side_m: Optional[float] = typer.Option(None, help="ArUco: marker side (m), overrides the shipped spec"),
    marker_id: Optional[int] = typer.Option(None, "--id", help="ArUco: marker id"),
) -> None:
    """Write a printable target at true size (PDF) and its spec (JSON for session.json's 'marker')."""
    from armsight.labeler.calibration.targets import MarkerSpec, load_marker_spec, shipped_spec, write_target_pdf

    if marker in ("aruco", "charuco"):
        spec = shipped_spec(marker)
    elif Path(marker).is_file():
        try:
            spec = load_marker_spec(marker)
        except ValueError as exc:
            raise InputError(str(exc), path=marker) from None
    else:
        raise InputError(f"--marker must be aruco, charuco or a spec JSON file, got '{marker}'")
    if spec.kind == "aruco" and (side_m is not None or marker_id is not None):
        spec = MarkerSpec.from_json(dict(spec.to_json(), **({"side_m": side_m} if side_m is not None else {}),
                                         **({"id": marker_id} if marker_id is not None else {})))
    elif side_m is not None or marker_id is not None:
        raise InputError("--side-m and --id apply to ArUco targets; give a ChArUco spec file instead")
    write_target_pdf(spec, out, paper.value)
    typer.echo(f"wrote {out} and {out.with_suffix('.json')} ({spec.describe()}; print at 100 %)")


@app.command("plan-poses")
@handles_input_errors
def plan_poses(
    robot: str = typer.Option("ur5", help="registry robot"),
    camera: Path = typer.Option(..., exists=True, dir_okay=False, help="camera JSON (or a session.json)"),
    calibration: Optional[Path] = typer.Option(None, help="rough calibration.json (T_camera_base and "
                                                          "T_flange_marker, or T_flange_camera and T_base_target); "
                                                          "default: a camera 1.5 m in front, or on the hand a "
                                                          "target 0.5 m in front"),
    mount: Optional[Mount] = typer.Option(None, help=MOUNT_HELP, show_default="the calibration's, else "
                                                                           "eye-to-hand"),
    marker: str = typer.Option("aruco", metavar=MARKER_METAVAR,
                               help="aruco or charuco (the shipped specs), or a spec JSON file"),
    count: int = typer.Option(20, help="poses to plan"),
    candidates: int = typer.Option(3000, help="random configurations to choose from"),
    seed: int = typer.Option(0, help="random seed"),
    out: Path = typer.Option(..., "--out", "-o", help="poses.csv to write (joints.csv format)"),
) -> None:
    """Suggest joint configurations that keep the target in view and most reduce the predicted uncertainty."""
    from armsight.labeler.calibration.planning import PlanConfig
    from armsight.labeler.calibration.planning import plan_poses as plan
    from armsight.labeler.calibration.result import load_calibration

    if count < 3:
        raise InputError(f"--count must be >= 3, got {count}")
    chosen = mount.library if mount else (load_calibration(calibration).mount if calibration else "eye_to_hand")
    with progress_display() as bar:
        task = bar.add_task("planning", total=None)
        result = plan(PlanConfig(robot, camera, calibration, marker, count, candidates, seed, mount=chosen), out,
                      progress=lambda d, t: bar.update(task, completed=d, total=t))
    pose = "T_flange_camera" if chosen == "eye_in_hand" else "T_camera_base"
    typer.echo(f"wrote {len(result.qs)} poses to {out}; predicted std of {pose} at "
               f"{result.sigma_px:g} px corner noise: translation {_fmt3(result.std_translation_mm)} mm, rotation "
               f"{_fmt3(result.std_rotation_deg, 4)} deg ({result.verdict})")


@app.command("calibrate-check")
@handles_input_errors
def calibrate_check(
    session: Path = typer.Argument(..., help="an RGB-D session (session.json, joints.csv, rgb/, depth/)"),
    calibration: Path = typer.Option(..., "--calibration", "-c", help="calibration.json to check"),
    frames: int = typer.Option(5, help="frames to use (spread over the session)"),
    refine: bool = typer.Option(False, "--refine", help="write the depth-corrected calibration to --out"),
    out: Optional[Path] = typer.Option(None, "--out", "-o", help="corrected calibration.json (with --refine)"),
) -> None:
    """Markerless check: ICP of the rendered robot surface against the measured depth."""
    from armsight.labeler.calibration.depth_check import check_calibration
    from armsight.labeler.calibration.result import Calibration, fixed_camera, load_calibration, save_calibration

    if refine and out is None:
        raise InputError("--refine needs --out FILE to write the depth-corrected calibration to (the "
                         "--calibration checked is not changed in place)")
    if frames < 1:
        raise InputError(f"--frames must be >= 1, got {frames}")
    calib = load_calibration(calibration)
    T_camera_base = fixed_camera(calib, calibration, "calibrate-check")
    with progress_display() as bar:
        task = bar.add_task("aligning", total=frames)
        res = check_calibration(session, T_camera_base, frames,
                                progress=lambda d, t: bar.update(task, completed=d, total=t))
    table = Table(title="armsight calibrate-check (depth ICP)")
    table.add_column("figure")
    table.add_column("value")
    table.add_row("base origin offset (mm)", f"{res.offset_mm:.2f}  (x y z: {_fmt3(res.offset_camera_mm, 2)})")
    table.add_row("rotation offset (deg)", f"{res.rotation_deg:.3f}")
    table.add_row("mean surface shift (mm)", f"{res.surface_shift_mm:.2f}")
    table.add_row("ICP residual before / after (mm)", f"{res.rms_before_mm:.2f} / {res.rms_after_mm:.2f}")
    table.add_row("frames used", f"{len(res.frames)} ({', '.join(map(str, res.frames))})")
    table.add_row("per-frame spread (mm, deg)", f"{res.spread_mm:.2f}, {res.spread_deg:.3f}")
    out_console.print(table)
    if refine:
        extra = dict(calib.extra, depth_check={"source": str(calibration), "offset_mm": res.offset_mm,
                                               "rotation_deg": res.rotation_deg, "frames": res.frames})
        save_calibration(out, Calibration(res.T_camera_base_refined, calib.T_flange_marker, extra))
        typer.echo(f"wrote {out}")

