"""`armsight experiment data|base|transfer|report`: the paper's UR -> iiwa experiment (see cli/experiment.py)."""

from __future__ import annotations

from pathlib import Path

import typer

from .app import _progress, app, handles_input_errors, out_console

experiment_app = typer.Typer(no_args_is_help=True, help="The paper's experiment: data, base model, transfer sweep.")
app.add_typer(experiment_app, name="experiment")

ROOT = typer.Option(Path("out/experiment"), "--root", help="experiment folder")
SCALE = typer.Option("paper", help="paper (about the paper's sample counts), small, or tiny")


@experiment_app.command("data")
@handles_input_errors
def data_cmd(root: Path = ROOT, scale: str = SCALE, workers: int = typer.Option(2, help="processes")) -> None:
    """Simulate every recording, calibrate each from its capture, label with that calibration."""
    from .experiment import build_data, experiment_recordings

    experiment_recordings(scale)
    with _progress() as bar:
        task = bar.add_task("recordings", total=None)
        summary = build_data(root, scale, workers, progress=lambda d, t, name: bar.update(
            task, completed=d, total=t, description=name))
    out_console.print(f"{len(summary['recordings'])} recordings; summary in {root / 'data.json'}")


@experiment_app.command("base")
@handles_input_errors
def base_cmd(root: Path = ROOT, scale: str = SCALE, epochs: int = typer.Option(40, help="epochs"),
             ship: bool = typer.Option(False, help="also write calibration_data/models/base_ur.pt (weights only)")) -> None:
    """Full training on the UR train recordings, evaluated on the held-out UR recordings."""
    from .experiment import ship_base_model, train_base

    result = train_base(root, epochs, scale)
    out_console.print({k: result["test"][k] for k in ("mask_pixel_accuracy", "type_accuracy",
                                                      "joint_error_median_cm", "base_error_median_cm")})
    if ship:
        out_console.print(f"wrote {ship_base_model(root / 'runs' / 'base_ur')}")


@experiment_app.command("transfer")
@handles_input_errors
def transfer_cmd(root: Path = ROOT, scale: str = SCALE,
                 base: Path = typer.Option(None, help="base run (default: ROOT/runs/base_ur)"),
                 scratch: bool = typer.Option(True, help="also train from scratch on the same samples")) -> None:
    """Transfer to the iiwa with 25 ... all samples (and from scratch); evaluate each on held-out recordings."""
    from .experiment import transfer_sweep, write_report

    rows = transfer_sweep(root, base or root / "runs" / "base_ur", scale=scale, scratch=scratch)
    out_console.print(f"{len(rows)} runs; report: {write_report(root)}")


@experiment_app.command("report")
@handles_input_errors
def report_cmd(root: Path = ROOT) -> None:
    """Write ROOT/report/ (Table II beside the paper's, Fig. 5b/5c) from the runs' results."""
    from .experiment import write_report

    out_console.print(f"report: {write_report(root)}")
