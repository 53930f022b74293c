"""Pictures and text people look at: loss curves, per-joint errors, the ADD CDF, the markdown report (the
overlays: inference/overlays.py).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from armsight.labeler.dataset import atomic_file  # noqa: E402

from ..networks.losses import TERMS  # noqa: E402
from .metrics import FIGURES, PERCENT_FIGURES  # noqa: E402


def _save(fig, path: Path) -> None:
    with atomic_file(path) as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)


def plot_loss_curves(log: list[dict], path: Path) -> None:
    """Total and the four named losses per epoch, training and validation (log rows of train.py)."""
    epochs = [r["epoch"] for r in log]
    fig, axes = plt.subplots(1, 5, figsize=(17, 3.2))
    for ax, term in zip(axes, ("total", *TERMS)):
        for split, style in (("train", "-o"), ("val", "--s")):
            key = f"{split}_{term}"
            if any(key in r for r in log):
                ax.plot(epochs, [r.get(key, np.nan) for r in log], style, ms=3, label=split)
        ax.set_title(term)
        ax.set_xlabel("epoch")
        values = [r.get(f"{split}_{term}", np.nan) for r in log for split in ("train", "val")]
        if np.nanmin(values) > 0:
            ax.set_yscale("log")
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    _save(fig, path)


def plot_per_joint_errors(per_joint: dict, path: Path) -> None:
    """Median and mean error (cm) of every joint, one group of bars per robot."""
    fig, ax = plt.subplots(figsize=(7, 3.5))
    offset = 0
    ticks, labels = [], []
    for robot, e in per_joint.items():
        n = len(e["median_cm"])
        x = np.arange(n) + offset
        ax.bar(x - 0.2, e["median_cm"], 0.4, color="tab:blue", label="median" if offset == 0 else None)
        ax.bar(x + 0.2, e["mean_cm"], 0.4, color="tab:orange", label="mean" if offset == 0 else None)
        ticks += list(x)
        labels += [f"{robot}\nJ{i}" if i == 0 else f"J{i}" for i in range(n)]
        offset += n + 1
    ax.set_xticks(ticks, labels, fontsize=8)
    ax.set_ylabel("joint position error (cm)")
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    _save(fig, path)


def plot_error_cdf(add_mm: np.ndarray, joint_errors_cm: np.ndarray, base_errors_cm: np.ndarray, path: Path) -> None:
    """Cumulative distributions: ADD per image (the curve whose 0-100 mm area is the AUC), joints, base."""
    fig, ax = plt.subplots(figsize=(6, 3.8))
    for values, label in ((np.asarray(add_mm) / 10.0, "ADD (mean joint error per image)"),
                          (joint_errors_cm, "every joint"), (base_errors_cm, "base")):
        v = np.sort(np.asarray(values))
        ax.step(v, np.arange(1, len(v) + 1) / len(v), where="post", label=label)
    ax.axvline(10.0, color="grey", lw=0.8, ls=":")
    ax.set_xlabel("error (cm); AUC is over 0-10 cm")
    ax.set_ylabel("fraction of images / points")
    ax.set_xlim(left=0)
    ax.set_ylim(0, 1.01)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


GROUP_FIGURES = ("mask_iou", "mask_pixel_accuracy", "type_accuracy", "joint_error_median_cm",
                 "joint_depth_error_median_cm", "joint_lateral_error_median_cm", "base_error_median_cm",
                 "add_auc_0_10cm", "keypoint_error_median_px", "pck_10px")


def fmt_value(key: str, value) -> str:
    """One figure as the report writes it: percent, 3 decimals for IoU and AUC, else by unit; '-' if none."""
    if value is None or (isinstance(value, float) and not np.isfinite(value)):
        return "-"
    if key in PERCENT_FIGURES:
        return f"{100 * value:.1f} %"
    if key.endswith("_mm") or key.endswith("_px"):
        return f"{value:.1f}"
    if key.endswith("_cm"):
        return f"{value:.2f}"
    return f"{value:.3f}"


def _with_ci(key: str, entry: dict | None) -> str:
    if not entry:
        return "-"
    lo, hi = entry["ci95"]
    return f"{fmt_value(key, entry['median'])} [{fmt_value(key, lo)}, {fmt_value(key, hi)}]"


def _group_table(rows: list[dict], first: list[tuple[str, str]]) -> list[str]:
    """Rows of groups: the ``first`` columns (header, key), then 'model / baseline' per GROUP_FIGURES."""
    head = [h for h, _ in first] + [FIGURES[k] for k in GROUP_FIGURES]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        cells = [str(r.get(k, "")) for _, k in first]
        cells += [f"{fmt_value(k, r['model'].get(k))} / {fmt_value(k, r.get('baseline', {}).get(k))}"
                  for k in GROUP_FIGURES]
        lines.append("| " + " | ".join(cells) + " |")
    return lines


def _pose_figure_rows(parts: list[tuple[str, dict]]) -> list[str]:
    """A table of the joint/base figures (not mask or type) across recordings, one column per (label, block)."""
    lines = ["| figure | " + " | ".join(label for label, _ in parts) + " |", "|---|" + "---|" * len(parts)]
    for k, label in FIGURES.items():
        if k in ("mask_iou", "mask_pixel_accuracy", "empty_mask_pixel_accuracy", "type_accuracy"):
            continue
        if any(k in p["across_recordings"]["model"] for _, p in parts):
            lines.append(f"| {label} | " + " | ".join(_with_ci(k, p["across_recordings"]["model"].get(k))
                                                     for _, p in parts) + " |")
    return lines


def markdown_report(metrics: dict, title: str = "armsight evaluation") -> str:
    """The markdown summary of ``metrics`` (evaluate's metrics.json): protocol, the across-recordings table
    (model vs baseline, mask IoU first), per camera model, per distance bin, per recording, all images."""
    m = metrics
    datasets = ", ".join(f"`{d}`" for d in m["datasets"])
    w, h = m["input_size"]
    base = m.get("baseline") or {}
    source = base.get("source", "-")
    detail = m.get("protocol_detail") or {}
    lines = [f"# {title}", "", f"run `{m['run']}`, dataset(s) {datasets}, {m['images']} images at input {w}x{h} "
             f"on {m['device']}", "",
             f"**Protocol: {m.get('protocol', 'unknown')}"
             + (" (the checkpoint lists no training recordings)" if m.get("protocol", "unknown") == "unknown" else "")
             + ".** Evaluated recordings: "
             f"{', '.join(detail.get('evaluated_recordings', [])) or '-'}"
             + (f"; of them the run trained on: {', '.join(detail['training_recordings_evaluated'])}"
                if detail.get("training_recordings_evaluated") else "") + "."
             + (f" Data: {m['data_source']}." if m.get("data_source") else ""), "",
             f"**Baseline: {source}.** For every image it predicts the same: the mean joint and base positions "
             "over all its samples (blind to the robot type), the per-pixel mean mask thresholded at 0.5 and the "
             f"majority robot type ({base.get('majority_robot', '-')}), scored with the same functions as the "
             "model.", ""]
    across = m.get("across_recordings")
    if across:
        lines += [f"## Across recordings ({across['recordings']} recordings)", "",
                  "Median over recordings of each recording's figure, with a 95 % bootstrap interval (recordings "
                  f"resampled with replacement, {across['resamples']} resamples).", "",
                  f"| figure | model | baseline: {source} |", "|---|---|---|"]
        for k, label in FIGURES.items():
            if k in across["model"] or k in across["baseline"]:
                lines.append(f"| {label} | {_with_ci(k, across['model'].get(k))} | "
                             f"{_with_ci(k, across['baseline'].get(k))} |")
    pipe = m.get("pipeline")
    if pipe:
        lines += ["", "## The whole pipeline (keypoint arch, full-resolution images)", "",
                  f"The figures above are the network's first stage, back-projected, as validation computes them. "
                  f"Here: {pipe['stages_note']} (`network`), then lifted without readings by fitting joint angles "
                  "and pose to them (`kinematic fit`). Cells: median over recordings [95 % interval]. The mask "
                  "and type rows are the pipeline's: its mask (the crop stage's inside its box) against the label "
                  "at the image's full resolution, its type from both stages (the tables above: stage 1 at the "
                  "input size).", ""]
        parts = [(k, pipe.get(k)) for k in ("network", "kinematic_fit")]
        parts = [(k, p) for k, p in parts if p]
        lines += _pose_figure_rows([(k.replace("_", " "), p) for k, p in parts])
        for k in ("mask_iou", "mask_pixel_accuracy", "type_accuracy"):
            if all(k in p["across_recordings"]["model"] for _, p in parts):
                lines.append(f"| {FIGURES[k]}, the pipeline's | " + " | ".join(
                    _with_ci(k, p["across_recordings"]["model"][k]) for _, p in parts) + " |")
        lines.append("| time per image (median, ms) | " + " | ".join(f"{p['ms_per_image_median']:.1f}"
                                                                    for _, p in parts) + " |")
        lines.append("| modes | " + " | ".join(", ".join(f"{a}: {b}" for a, b in p["modes"].items())
                                               for _, p in parts) + " |")
    fixed = (pipe or {}).get("fixed_camera")
    if fixed:
        errors = fixed.get("recording_pose_errors", {})
        shared_base = errors.get("base_error_cm")
        lines += ["", "## Image only, one fixed camera", "",
                  "No joint readings; each recording is one fixed camera, so its frames share one robot type (the "
                  "frames' type probabilities together) and one `T_camera_base` (fitted to all frames' keypoints "
                  "together, robust to frames whose keypoints are wrong), then each frame's joint angles with that "
                  "base held fixed (`estimator/inference/fixed_camera.py`, `predict --fixed-camera`). Its own "
                  "protocol: not the per-image figures above. Cells: median over recordings [95 % interval].", ""]
        lines += _pose_figure_rows([("fixed camera", fixed)])
        lines.append("| the shared base's error (cm): median / p75 / max | "
                     + (f"{shared_base['median']:.2f} / {shared_base['p75']:.2f} / {shared_base['max']:.2f}"
                        if shared_base else "-") + " |")
        lines.append(f"| recordings whose type is right | {errors.get('type_correct', 0)} of "
                     f"{errors.get('recordings', 0)} |")
        lines.append(f"| recordings whose shared fit failed | {errors.get('failed', 0)} |")
        lines.append(f"| time per image (median, ms) | {fixed['ms_per_image_median']:.1f} |")
    lifted = m.get("with_joint_readings")
    if lifted:
        modes = ", ".join(f"{k}: {v}" for k, v in lifted["modes"].items())
        ar = lifted["across_recordings"]["model"]
        how = ("The forward kinematics at the sample's joint readings placed on the network's 3D keypoints (after "
               "its stages) by a rigid fit weighted by their in-frame probabilities; RANSAC PnP of the 2D keypoints "
               "instead: joint median "
               + _with_ci("joint_error_median_cm", ((pipe.get("with_joint_readings_pnp") or {}).get(
                   "across_recordings") or {}).get("model", {}).get("joint_error_median_cm")) if pipe else
               "The network's base and joints projected to 2D and lifted by RANSAC PnP against the forward "
               "kinematics at the sample's joint readings")
        lines += ["", f"## With joint readings ({lifted['images']} images; {modes})", "",
                  how + " (mask and type: the pipeline's, above).", "",
                  "| figure | pooled | across recordings |", "|---|---|---|"]
        for k, label in FIGURES.items():
            if k in lifted and k not in ("mask_iou", "mask_pixel_accuracy", "type_accuracy"):
                lines.append(f"| {label} | {fmt_value(k, lifted[k])} | {_with_ci(k, ar.get(k))} |")
    recs = [(label, (pipe or {}).get(key)) for key, label in
            (("with_joint_readings_recording", "keypoints"), ("with_joint_readings_silhouette", "+ silhouette"))]
    recs = [(label, r) for label, r in recs if r]
    if recs:
        lines += ["", "## With joint readings, one pose per recording", "",
                  "The camera is fixed during a recording, so one `T_camera_base` is fitted to all its frames: to "
                  "the 2D keypoints and depths together (`keypoints`, `estimator/inference/recording_pose.py`), then "
                  "aligned to the network's masks by rendering the robot at FK(q) (`+ silhouette`, "
                  "`estimator/inference/silhouette.py`); what `armsight locate-camera` does. FK at each frame's "
                  "readings is placed with it. Cells: median over recordings [95 % interval].", ""]
        lines += _pose_figure_rows(recs)
        for k, label in (("translation_error_cm", "T_camera_base translation error (cm)"),
                         ("rotation_error_deg", "T_camera_base rotation error (deg)")):
            cells = []
            for _, r in recs:
                e = r.get("recording_pose_errors", {}).get(k)
                cells.append(f"{e['median']:.1f} / {e['p75']:.1f} / {e['max']:.1f}" if e else "-")
            lines.append(f"| {label}: median / p75 / max | " + " | ".join(cells) + " |")
        lines.append("| recordings whose fit failed | " + " | ".join(
            f"{r.get('recording_pose_errors', {}).get('failed', 0)} of "
            f"{r.get('recording_pose_errors', {}).get('recordings', 0)}" for _, r in recs) + " |")
    if m.get("by_camera_model"):
        lines += ["", "## Per camera model (images pooled; cells: model / baseline)", ""]
        lines += _group_table(m["by_camera_model"], [("camera model", "camera_model"), ("recordings", "recordings"),
                                                     ("images", "images")])
    if m.get("by_distance_bin"):
        lines += ["", "## Per distance bin (true base distance from the camera; images pooled; cells: model / "
                  "baseline)", ""]
        lines += _group_table(m["by_distance_bin"], [("base distance", "distance_bin"), ("images", "images")])
    if m.get("per_recording"):
        lines += ["", "## Per recording (cells: model / baseline)", ""]
        lines += _group_table(m["per_recording"], [("recording", "recording"), ("camera model", "camera_model"),
                                                   ("images", "images")])
    lines += ["", "## All images pooled", "", f"| figure | model | baseline: {source} |", "|---|---|---|"]
    for k, label in FIGURES.items():
        if k in m:
            lines.append(f"| {label} | {fmt_value(k, m[k])} | {fmt_value(k, base.get(k))} |")
    lines += [f"| joint error mean | {fmt_value('x_cm', m['joint_error_mean_cm'])} | - |",
              f"| ADD mean | {fmt_value('x_mm', m['add_mean_mm'])} mm | - |",
              f"| base error mean | {fmt_value('x_cm', m['base_error_mean_cm'])} cm | - |",
              f"| forward time, batch 1 | {m['forward_ms_per_image']['batch_1']:.2f} ms/image | |",
              f"| forward time, batch 32 | {m['forward_ms_per_image']['batch_32']:.2f} ms/image | |"]
    n = max(len(e["median_cm"]) for e in m["joint_error_per_joint"].values())
    lines += ["", "Joint error per joint (cm, median / mean; depth / lateral median):", "",
              "| robot | " + " | ".join(f"J{i}" for i in range(n)) + " |", "|---|" + "---|" * n]
    for robot, e in m["joint_error_per_joint"].items():
        cells = [f"{a:.2f} / {b:.2f}" for a, b in zip(e["median_cm"], e["mean_cm"])]
        lines.append(f"| {robot} | " + " | ".join(cells + [""] * (n - len(cells))) + " |")
        if "depth_median_cm" in e:
            cells = [f"{a:.2f} / {b:.2f}" for a, b in zip(e["depth_median_cm"], e["lateral_median_cm"])]
            lines.append(f"| {robot} depth / lateral | " + " | ".join(cells + [""] * (n - len(cells))) + " |")
    lines += ["", "![per-joint error](per_joint_error.png)", "", "![error CDF](error_cdf.png)", "",
              f"Overlays in `overlays/` ({m['overlays']} images): true joints green crosses, predicted red "
              "circles, base magenta (true cross, predicted circle), predicted mask tinted blue.", ""]
    return "\n".join(lines)
