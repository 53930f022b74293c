"""`armsight` commands for the estimator: train (and transfer), evaluate, predict, export-model."""

from __future__ import annotations

import contextlib
import re
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from armsight.labeler.errors import InputError

from .app import TransferLayers, app, console, fail, handles_input_errors, out_console, progress_display


def _warn(message: str) -> None:
    typer.echo(f"warning: {message}", err=True)


def _parse_size(text: str) -> tuple[int, int]:
    try:
        w, h = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise InputError(f"--input-size must be WIDTHxHEIGHT (e.g. 128x106 or 256x212), got '{text}'") from None
    return w, h


class Arch(str, Enum):
    keypoint = "keypoint"
    m18 = "m18"


class Encoder(str, Enum):
    """estimator.encoders.ENCODERS."""
    small = "small"
    lite0 = "lite0"


class Appearance(str, Enum):
    """estimator.train.APPEARANCES."""
    render = "render"
    wide = "wide"


class Readings(str, Enum):
    rigid = "rigid"
    pnp = "pnp"
    recording = "recording"


class ValSplit(str, Enum):
    """estimator.data.VAL_SPLITS."""
    recording = "recording"
    frame = "frame"


DEVICE_METAVAR = "<auto|cpu|cuda|cuda:N>"


def checked_device(value: str) -> str:
    """``--device``: a choice, but cuda:N has any N, so a checked string rather than an Enum."""
    if value in ("auto", "cpu", "cuda") or re.fullmatch(r"cuda:\d+", value):
        return value
    raise typer.BadParameter(f"'{value}' is not one of 'auto', 'cpu', 'cuda', 'cuda:N'.")


def _device_option(help: str):
    return typer.Option("auto", parser=checked_device, metavar=DEVICE_METAVAR, help=help)


class _TrainProgress:
    """A rich progress bar per epoch showing the running losses."""

    def __init__(self, bar):
        self.bar, self.tasks = bar, {}

    def __call__(self, event: dict) -> None:
        phase = event["phase"]
        key = (phase, event.get("epoch"))
        if key not in self.tasks:
            label = "feature cache" if phase == "cache" else \
                f"epoch {event['epoch'] + 1}/{event['epochs']}" + (" validating" if phase == "validate" else "")
            self.tasks[key] = self.bar.add_task(label, total=event.get("steps"))
        task = self.tasks[key]
        desc = None
        if "losses" in event:
            losses = event["losses"]
            desc = f"epoch {event['epoch'] + 1}/{event['epochs']}  " + "  ".join(
                f"{k.replace('_', ' ')} {v:.3f}" for k, v in losses.items())
        self.bar.update(task, completed=event["step"], total=event.get("steps"),
                        **({"description": desc} if desc else {}))


@app.command("train")
@handles_input_errors
def train_cmd(
    datasets: Optional[list[Path]] = typer.Argument(None, help="labelled dataset folders (one model for all "
                                                               "their robots); not needed with --resume"),
    out: Path = typer.Option(..., "--out", "-o", help="run folder: checkpoint.pt, config.json, log.csv, "
                                                      "loss_curves.png"),
    base_run: Optional[Path] = typer.Option(None, "--from", help="start from this run's model"),
    arch: Arch = typer.Option(Arch.keypoint, help="keypoint: heatmap keypoints + scale-free depths, lifted with "
                                                  "the camera's intrinsics (works on other cameras); m18: the "
                                                  "paper's network (camera-frame XYZ regression)"),
    transfer: bool = typer.Option(False, "--transfer",
                                  help="with --from: freeze the early layers (m18: all convolutions but the "
                                       "last two of the mask branch; keypoint: all but the last up block and "
                                       "the heads), grow the joint and type outputs"),
    resume: bool = typer.Option(False, "--resume", help="continue the run in --out from its checkpoint"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing run folder"),
    epochs: Optional[int] = typer.Option(None, help="epochs to train; with --resume, a new total (left out: the "
                                                    "run's saved total), the learning rate then that of a run "
                                                    "planned this long (a finished run's goes up again)",
                                         show_default="30, or with --resume the saved total"),
    batch_size: int = typer.Option(16, help="global mini-batch (shared by data-parallel processes)"),
    lr: float = typer.Option(1e-3, help="initial learning rate"),
    lr_final: float = typer.Option(1e-6, help="learning rate the cosine decay ends at"),
    input_size: Optional[str] = typer.Option(None, help="network input WIDTHxHEIGHT; default keypoint 256x212 "
                                                        "(the paper's), m18 128x106"),
    crop_probability: float = typer.Option(0.3, help="keypoint arch: share of training images zoomed onto the "
                                                     "robot (what the second, crop stage sees)"),
    width: int = typer.Option(16, help="channels of the first convolution (later layers are multiples; "
                                       "a pretrained encoder's decoder has 4x this)"),
    encoder: Encoder = typer.Option(Encoder.small, help="keypoint arch: small: the 0.4 M-parameter trunk written "
                                    "here; lite0: EfficientNet-Lite0 (3.4 M) from its ImageNet weights"),
    encoder_pretrained: bool = typer.Option(True, help="a pretrained encoder starts from its ImageNet weights "
                                            "(BatchNorm statistics frozen); off: random weights, batch statistics"),
    encoder_frozen_blocks: int = typer.Option(0, help="a pretrained encoder's stem and first N blocks stay as "
                                              "loaded (3: everything to stride 4)"),
    appearance: Appearance = typer.Option(Appearance.render, help="keypoint arch: render: the robot as "
                                          "rendered; wide: random robot materials, lights, vignetting, photo "
                                          "backgrounds, wider colour and sensor jitter (estimator/data/appearance.py)"),
    val_fraction: float = typer.Option(0.2, help="validation share of the seeded split (of the recordings, or of "
                                                 "the frames with --val-split frame)"),
    val_split: ValSplit = typer.Option(ValSplit.recording, help="recording: validate on whole held-out "
                                                                "recordings; frame: the paper's random 80/20 of "
                                                                "frames (frames of the training recordings, not "
                                                                "held-out). One recording: frame split, with a "
                                                                "warning"),
    seed: int = typer.Option(0, help="seed of split, order, augmentation and initialisation"),
    augment: bool = typer.Option(True, help="keypoint: exact geometric warps (zoom, shift, turn, crops; "
                                            "intrinsics follow), new backgrounds, occluders, colour, blur, "
                                            "noise; m18: colour jitter, noise and blur only"),
    w_mask: float = typer.Option(1.0, help="m18 loss weight W_mask"),
    w_joints: float = typer.Option(1.5, help="m18 loss weight W_Jcoords"),
    w_base: float = typer.Option(1.5, help="m18 loss weight W_Bcoords"),
    w_type: float = typer.Option(0.3, help="m18 loss weight W_type"),
    device: str = _device_option("auto: CUDA when present, else the CPU"),
    loader_workers: int = typer.Option(0, "--loader-workers", help="DataLoader worker processes per training "
                                                                   "process (0: load in the training process)"),
    feature_cache: bool = typer.Option(True, help="transfer: train on cached frozen-layer outputs"),
    transfer_layers: TransferLayers = typer.Option(TransferLayers.last, help="transfer: last: train only the "
                                                   "layers --transfer names (the paper's); all: fine-tune the "
                                                   "whole network (no feature cache)"),
    cache_mb: float = typer.Option(1024.0, help="feature cache memory budget (MB); beyond it, on disk"),
    nproc: int = typer.Option(1, help="data-parallel CPU processes on this machine (gloo); for GPUs or "
                                      "several machines use torchrun (README)"),
    tune: bool = typer.Option(True, help="keypoint arch: at the end, choose the inference settings, mask "
                                         "threshold and silhouette gate on the validation data (armsight tune)"),
) -> None:
    """Train the estimator on labelled datasets, transfer it to a new robot, or resume a run; then tune it on
    its validation data (keypoint arch)."""
    from armsight.estimator.evaluation.report import fmt_value
    from armsight.estimator.networks.losses import LossWeights
    from armsight.estimator.training.config import TrainConfig, TrainingInterrupted
    from armsight.estimator.training.distributed import dist_from_env, spawn_train, train_from_env
    from armsight.estimator.training.loop import resume_config

    if resume:
        config = resume_config(out, epochs=epochs, device=device if device != "auto" else None,
                               workers=loader_workers or None)
        if datasets:
            config.datasets = [str(d) for d in datasets]
    else:
        if not datasets:
            raise InputError("give at least one DATASET (or --resume a run)")
        if transfer and base_run is None:
            raise InputError("--transfer needs --from BASE_RUN")
        if not 0.0 <= crop_probability <= 1.0:
            raise InputError(f"--crop-probability must be within 0..1, got {crop_probability:g}")
        w, h = _parse_size(input_size) if input_size else (None, None)
        config = TrainConfig(datasets=[str(d) for d in datasets], out=str(out), arch=arch.value, input_width=w,
                             input_height=h, width=width, crop_probability=crop_probability,
                             epochs=30 if epochs is None else epochs, batch_size=batch_size, lr=lr,
                             lr_final=lr_final, val_fraction=val_fraction, val_split=val_split.value, seed=seed,
                             augment=augment,
                             weights=LossWeights(w_mask, w_joints, w_base, w_type), device=device,
                             workers=loader_workers,
                             base_run=str(base_run) if base_run else None, transfer=transfer,
                             feature_cache=feature_cache, cache_mb=cache_mb,
                             transfer_layers=transfer_layers.value, encoder=encoder.value,
                             encoder_pretrained=encoder_pretrained, encoder_frozen_blocks=encoder_frozen_blocks,
                             appearance=appearance.value)
        if transfer_layers is not TransferLayers.last and not transfer:
            raise InputError("--transfer-layers needs --transfer")
    if nproc < 1:
        raise InputError(f"--nproc must be >= 1, got {nproc}")
    if nproc > 1:
        console.print(f"training with {nproc} gloo processes (rank 0 writes {out})")
        spawn_train(config, nproc, resume=resume, overwrite=overwrite)
        typer.echo(f"trained {config.epochs} epochs into {out}")
        return
    info = dist_from_env()
    is_main = info is None or info.is_main
    try:
        with progress_display() as bar:
            result = train_from_env(config, resume=resume, overwrite=overwrite,
                                    progress=_TrainProgress(bar) if is_main else None, warn=_warn)
    except TrainingInterrupted as exc:
        fail(f"interrupted at epoch {exc.epoch + 1}, step {exc.step}: saved {exc.checkpoint}; continue with "
              f"`armsight train --out {out} --resume`", 130)
    if not is_main:
        return
    for note in result.notes:
        console.print(note)
    if result.log:
        last = result.log[-1]
        table = Table(title=f"armsight train: epoch {last['epoch']}")
        table.add_column("loss")
        table.add_column("train", justify="right")
        table.add_column("validation", justify="right")
        for term in ("total", *config.terms()):
            table.add_row(term, f"{last[f'train_{term}']:.4f}", "")
        for term in ("mask", "joints", "base", "type"):
            table.add_row(f"{term} (paper's loss)", "", f"{last.get(f'val_{term}', float('nan')):.4f}")
        out_console.print(table)
        if "val_joint_error_median_cm" in last:
            meta = result.meta
            base = meta.get("val_baseline") or {}

            def beside(key: str, value: float, unit: str = "") -> str:
                text = fmt_value(key, value) + unit
                return f"{text} (training mean {fmt_value(key, base[key])}{unit})" if key in base else text

            out_console.print(f"validation on {meta.get('val_protocol', 'unknown')} "
                              f"({len(meta.get('val_sessions', []))} recording(s)): mask IoU "
                              f"{beside('mask_iou', last.get('val_mask_iou', float('nan')))}, joint error median "
                              f"{beside('joint_error_median_cm', last['val_joint_error_median_cm'], ' cm')}, base "
                              f"{beside('base_error_median_cm', last['val_base_error_median_cm'], ' cm')}, mask "
                              f"accuracy {beside('mask_pixel_accuracy', last['val_mask_accuracy'])}; "
                              f"{last['images_per_s']:.1f} images/s")
    typer.echo(f"wrote {out}/checkpoint.pt, log.csv, loss_curves.png ({result.epochs_done} epochs)")
    if tune and config.arch == "keypoint" and result.meta.get("val_sessions"):
        from armsight.estimator.evaluation.tune import STEPS

        _tune(out, Path(config.datasets[0]), 30, STEPS, write=True)


@app.command("evaluate")
@handles_input_errors
def evaluate_cmd(
    run: Path = typer.Argument(..., help="run folder (or checkpoint.pt)"),
    datasets: Optional[list[Path]] = typer.Argument(None, help="labelled dataset folders to evaluate on"),
    real: bool = typer.Option(False, "--real", help="the real protocol: the real photos shipped in "
                              "calibration_data/real/ (joint readings and calibration from their source), "
                              "labelled RGB-only, instead of DATASETS"),
    out: Path = typer.Option(..., "--out", "-o", "--report", "-r",
                             help="report folder: metrics.json, report.md, report.html, plots, overlays"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing report folder"),
    overlays: int = typer.Option(12, help="overlay images to write"),
    batch_size: int = typer.Option(16, help="images per forward pass"),
    timing_repeats: int = typer.Option(20, min=1, help="forward passes timed per batch size (batch 1 and 32)"),
    device: str = _device_option("auto: CUDA when present, else the CPU"),
    silhouette: bool = typer.Option(True, help="with joint readings, align each recording's pose to the "
                                    "masks (keypoint arch; about 1 min a recording on a 2-core CPU)"),
    full_resolution: bool = typer.Option(False, "--full-resolution",
                                         help="render the silhouette step at the camera's resolution, not half "
                                              "of it: about twice the time, closer on the held-out recordings "
                                              "(docs/benchmarks.md)"),
) -> None:
    """Mask IoU/accuracy, type accuracy, 3D joint and base errors (depth, lateral), ADD/AUC, 2D px error/PCK,
    per recording and across recordings beside the predict-the-training-mean baseline; report and overlays."""
    from armsight.estimator.evaluation.evaluate import EvaluateConfig, evaluate_run
    from armsight.estimator.inference.silhouette import render_scale

    if real == bool(datasets):
        raise InputError("give DATASETS or --real (the real protocol), not both" if real else
                         "give at least one DATASET, or --real")
    with contextlib.ExitStack() as stack:
        source = None
        if real:
            import tempfile

            from armsight.estimator.data.real import REAL_PROTOCOL, real_datasets

            labelled = real_datasets(stack.enter_context(tempfile.TemporaryDirectory(prefix="armsight-real-")))
            datasets, source = [labelled.path], f"{REAL_PROTOCOL}: real photos ({', '.join(labelled.recordings)})"
        config = EvaluateConfig(str(run), [str(d) for d in datasets], str(out), batch_size=batch_size,
                                overlays=overlays, device=device, silhouette=silhouette,
                                silhouette_scale=render_scale(full_resolution), data_source=source,
                                timing_repeats=timing_repeats,
                                own_mean_baseline=real)
        with progress_display() as bar:
            task = bar.add_task("evaluating", total=None)
            m = evaluate_run(config, overwrite=overwrite, warn=_warn,
                             progress=lambda d, t: bar.update(task, completed=d, total=t))
    from armsight.estimator.evaluation.metrics import FIGURES
    from armsight.estimator.evaluation.report import fmt_value

    across = m["across_recordings"]
    table = Table(title=f"armsight evaluate: {m['images']} images, {across['recordings']} recording(s); "
                        f"protocol: {m['protocol']}")
    table.add_column("figure (median over recordings)")
    table.add_column("model", justify="right")
    table.add_column(f"baseline: {m['baseline']['source']}", justify="right")
    for key, label in FIGURES.items():
        if key in across["model"]:
            table.add_row(label, fmt_value(key, across["model"][key]["median"]),
                          fmt_value(key, across["baseline"].get(key, {}).get("median")))
    table.add_row("forward batch 1 / 32 (ms/image)", f"{m['forward_ms_per_image']['batch_1']:.2f} / "
                                                     f"{m['forward_ms_per_image']['batch_32']:.2f}", "")
    out_console.print(table)
    if m.get("own_mean_baseline"):
        own = m["own_mean_baseline"]
        typer.echo(f"the frames' own mean pose (optimistic: it knows them): joint median "
                   f"{fmt_value('joint_error_median_cm', own.get('joint_error_median_cm'))} cm, mask IoU "
                   f"{fmt_value('mask_iou', own.get('mask_iou'))}")
    for key, how in (("with_joint_readings_recording", "fitted to the keypoints"),
                     ("with_joint_readings_silhouette", "then aligned to the masks")):
        rec = (m.get("pipeline") or {}).get(key)
        if rec:
            joint = rec["across_recordings"]["model"].get("joint_error_median_cm", {}).get("median")
            pose = rec.get("recording_pose_errors", {}).get("translation_error_cm", {}).get("median")
            if joint is not None and pose is not None:
                typer.echo(f"with joint readings, one T_camera_base per recording {how}: joint median {joint:.1f} "
                           f"cm, T_camera_base translation error {pose:.1f} cm (median over recordings)")
    typer.echo(f"wrote {out}/metrics.json, report.md, report.html, per_joint_error.png, error_cdf.png, overlays/")


def _print_inference(choice, dataset: Path) -> None:
    table = Table(title=f"test-time flip and stage mix: {choice.images} images of {choice.recordings} recordings "
                        f"of {dataset} ({choice.protocol})")
    for column in ("flip", "stage 1 share", "joint median, kinematic fit (cm)", "base median, kinematic fit (cm)",
                   "joint median, network keypoints (cm)", "mask IoU (mean)", "type"):
        table.add_column(column, justify="right")
    for t in choice.table:
        network = t.get("joint_median_cm_network")     # an older choice lacks it
        table.add_row("yes" if t["test_time_flip"] else "no", f"{t['stage_mix']:.2f}", f"{t['joint_median_cm']:.2f}",
                      f"{t['base_median_cm']:.2f}", "-" if network is None else f"{network:.2f}",
                      f"{100 * t['mask_iou_mean']:.1f} %", f"{100 * t['type_accuracy']:.1f} %")
    out_console.print(table)
    typer.echo(f"chosen: flip {'on' if choice.test_time_flip else 'off'}, stage mix {choice.stage_mix:.2f} "
               f"({choice.rule})")
    fits = Table(title="the kinematic fit's depth weight, at the chosen flip and stage mix")
    for column in ("depth weight", "joint median (cm)", "base median (cm)"):
        fits.add_column(column, justify="right")
    for t in choice.fit_table:
        fits.add_row(f"{t['fit_depth_weight']:g}", f"{t['joint_median_cm']:.2f}", f"{t['base_median_cm']:.2f}")
    out_console.print(fits)
    typer.echo(f"chosen: fit depth weight {choice.fit_depth_weight:g} ({choice.fit_rule})")


def _print_threshold(choice, dataset: Path) -> None:
    table = Table(title=f"mask threshold: {choice.images} images of {choice.recordings} recordings of {dataset} "
                        f"({choice.protocol})")
    for column in ("threshold", "mean IoU", "median IoU", "mask area / label area (median)"):
        table.add_column(column, justify="right")
    for t in choice.table:
        ratio = t["median_area_ratio"]
        table.add_row(f"{t['threshold']:.2f}", f"{t['mean_iou']:.3f}", f"{t['median_iou']:.3f}",
                      "-" if ratio is None else f"{ratio:.3f}")
    out_console.print(table)
    typer.echo(f"chosen threshold: {choice.chosen:.2f} ({choice.rule})")


def _print_gate(choice, dataset: Path) -> None:
    table = Table(title=f"silhouette gate: {len(choice.recordings)} validation recordings of {dataset}")
    for column in ("gate", "refinements kept", "median (cm)", "p75 (cm)", "worst (cm)"):
        table.add_column(column, justify="right")
    for t in choice.table:
        table.add_row(f"{t['gate']:.2f}", str(t["kept"]), f"{t['median_cm']:.2f}", f"{t['p75_cm']:.2f}",
                      f"{t['max_cm']:.1f}")
    out_console.print(table)
    typer.echo(f"chosen gate: {choice.chosen:.2f} ({choice.rule})")


PRINTERS = {"tune-inference": _print_inference, "mask-threshold": _print_threshold, "silhouette-gate": _print_gate}


def _tune(run: Path, dataset: Path, recordings: int, steps: tuple[str, ...], write: bool) -> None:
    """Run the tuning ``steps`` (estimator/evaluation/tune.py) with progress, print each table, say what was written."""
    from armsight.estimator.evaluation.tune import tune_run

    with progress_display() as bar:
        tasks: dict[str, int] = {}

        def progress(step: str, done: int, total: int) -> None:
            if step not in tasks:
                tasks[step] = bar.add_task(step, total=None)
            bar.update(tasks[step], completed=done, total=total)

        result = tune_run(run, dataset, recordings, steps, write=write, progress=progress)
    for step, choice in result.choices.items():
        PRINTERS[step](choice, dataset)
    for step, reason in result.skipped.items():
        console.print(f"{step}: skipped ({reason}); the checkpoint keeps its setting")
    if write and result.choices:
        typer.echo(f"wrote {', '.join(result.choices)} into {run}")


RECORDINGS = typer.Option(30, min=1, help="validation recordings to choose on (the first, sorted)")


@app.command("tune")
@handles_input_errors
def tune_cmd(
    run: Path = typer.Argument(..., help="keypoint-arch run folder (or checkpoint.pt) to tune"),
    dataset: Path = typer.Argument(..., help="the labelled dataset it trained on (its validation recordings, "
                                             "or for a frame split its validation frames, are used)"),
    recordings: int = RECORDINGS,
) -> None:
    """Choose the model's inference settings (test-time flip, stage mix, the fit's depth weight), then its mask
    threshold, then its silhouette gate, each on its validation data and kept in the checkpoint (train runs
    this at its end)."""
    from armsight.estimator.evaluation.tune import STEPS

    _tune(run, dataset, recordings, STEPS, write=True)


def _single_step(name: str, help_text: str):
    """An expert command for one tuning step (hidden from --help: ``armsight tune`` runs them all in order)."""
    @app.command(name, hidden=True, help=help_text)
    @handles_input_errors
    def command(run: Path = typer.Argument(..., help="keypoint-arch run folder (or checkpoint.pt) to tune"),
                dataset: Path = typer.Argument(..., help="the labelled dataset it trained on"),
                recordings: int = RECORDINGS,
                write: bool = typer.Option(True, help="set the chosen setting in the checkpoint (atomically); "
                                                      "--no-write only prints the table")) -> None:
        _tune(run, dataset, recordings, (name,), write)
    return command


tune_inference_cmd = _single_step("tune-inference", "Expert step of `armsight tune`: choose the test-time flip, "
                                  "stage mix and the fit's depth weight on validation images.")
mask_threshold_cmd = _single_step("mask-threshold", "Expert step of `armsight tune`: choose the mask threshold "
                                  "on validation images (after tune-inference).")
silhouette_gate_cmd = _single_step("silhouette-gate", "Expert step of `armsight tune`: choose the silhouette "
                                   "gate on validation recordings (after mask-threshold).")


@app.command("predict")
@handles_input_errors
def predict_cmd(
    run: Path = typer.Argument(..., help="run folder (or checkpoint.pt)"),
    images: list[Path] = typer.Argument(..., help="image files or folders of images"),
    out: Path = typer.Option(..., "--out", "-o", help="folder for NAME.json, NAME_mask.png, NAME_overlay.png"),
    camera: Optional[Path] = typer.Option(None, help="camera JSON (or a session.json) of the images: the keypoint "
                                                     "arch back-projects with it (any calibrated camera); default: "
                                                     "the training dataset's camera"),
    joints: Optional[Path] = typer.Option(None, help="joints.csv (docs/formats.md) of joint readings, matched to "
                                                     "images by frame number (the last number in the file name): "
                                                     "keypoints lifted with the robot's kinematics"),
    readings: Readings = typer.Option(Readings.rigid, help="with --joints: rigid (FK at the readings placed on the "
                                                          "network's 3D keypoints; default) or pnp (RANSAC PnP of "
                                                          "its 2D keypoints against FK), per image; recording: "
                                                          "the images are of one fixed camera, one T_camera_base "
                                                          "fitted to all of them (much better: see README)"),
    robot: Optional[str] = typer.Option(None, help="keypoint arch: the robot in the images when known (as with "
                                                   "--joints): its size sets the depths instead of the predicted "
                                                   "type's"),
    refine: bool = typer.Option(True, help="keypoint arch: second stage on a full-resolution crop of the robot"),
    fit: bool = typer.Option(True, help="keypoint arch, images without readings: fit joint angles and pose to the "
                                        "keypoints (also gives the joint angles)"),
    fixed_camera: bool = typer.Option(False, "--fixed-camera",
                                      help="keypoint arch: the images are of one fixed camera: one robot type and "
                                           "one T_camera_base fitted to all of them, then each image's joints with "
                                           "it held fixed (with --joints: what --readings recording does)"),
    full_resolution: bool = typer.Option(False, "--full-resolution",
                                         help="with --readings recording: render the silhouette step at the "
                                              "camera's resolution, not half of it (about twice the time)"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing output folder"),
    device: str = _device_option("auto: CUDA when present, else the CPU"),
) -> None:
    """Mask, robot type, base and joint positions (camera frame) for each image, with an overlay; the keypoint
    arch also gives joint angles and T_camera_base, and says which mode produced each prediction."""
    from armsight.estimator.inference.predict import predict_images
    from armsight.labeler.camera import load_camera

    cam = None
    if camera is not None:
        if not camera.is_file():
            raise InputError("camera file not found", path=camera)
        try:
            cam = load_camera(camera)
        except (ValueError, KeyError) as exc:
            raise InputError(f"not a camera: {exc}", path=camera) from None
    with progress_display() as bar:
        task = bar.add_task("predicting", total=None)
        records = predict_images(run, images, out, cam, overwrite=overwrite, device=device, warn=_warn,
                                 progress=lambda d, t: bar.update(task, completed=d, total=t), joints=joints,
                                 refine=refine, fit=fit, readings=readings.value, robot=robot,
                                 full_resolution=full_resolution, fixed_camera=fixed_camera)
    for r in records:
        mode = f", {r['mode']}" if "mode" in r else ""
        out_console.print(f"{Path(r['image']).name}: {r['robot']} ({r['type_probabilities'][r['robot']]:.2f}), "
                          f"base {', '.join(f'{v:.3f}' for v in r['base_camera_m'])} m, mask "
                          f"{100 * r['mask_fraction']:.1f} %{mode}")
    typer.echo(f"wrote {len(records)} predictions to {out}")


@app.command("export-model")
@handles_input_errors
def export_model_cmd(
    run: Path = typer.Argument(..., help="run folder (or checkpoint.pt)"),
    out: Path = typer.Option(..., "--out", "-o", "--onnx", help="ONNX file to write"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace an existing file"),
) -> None:
    """Export the model to ONNX and check onnxruntime reproduces PyTorch's outputs."""
    from armsight.estimator.networks.onnx import export_run

    diffs = export_run(run, out, overwrite=overwrite)
    typer.echo(f"wrote {out}; onnxruntime vs PyTorch max abs difference {max(diffs.values()):.2e}")
