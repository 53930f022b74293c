"""Validation curves of training runs, one plot: is a run still improving, and where does a continued run start?

``python benchmarks/learning_curve.py LABEL=LOG.csv[@EPOCHS] [...] --out PNG``

Each LOG is a run's ``log.csv`` (``armsight train``); ``@EPOCHS`` shifts a run that continued another by that
many epochs (``--from`` a finished run). Plots the validation joint median (cm) and mask IoU against the
epoch, and prints per run the median over its last quarter of epochs and the change over that quarter, the
"flat over the last quarter" rule of the training issue.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path


def read_curve(path: Path, offset: int = 0) -> list[dict]:
    """One dict per epoch: epoch (shifted), joint median cm, mask IoU, CPU-hours where the log has them."""
    rows = []
    for r in csv.DictReader(path.open()):
        rows.append({"epoch": int(r["epoch"]) + offset, "joints_cm": float(r["val_joint_error_median_cm"]),
                     "mask_iou": float(r["val_mask_iou"]),
                     "cpu_hours": float(r["cpu_hours"]) if r.get("cpu_hours") else None})
    if not rows:
        raise SystemExit(f"error: {path}: no epochs in the log")
    return rows


def last_quarter(rows: list[dict]) -> dict:
    """Median and first-to-last change of the joint median over the last quarter of the epochs."""
    tail = rows[-max(2, len(rows) // 4):]
    values = sorted(r["joints_cm"] for r in tail)
    return {"epochs": f"{tail[0]['epoch']}-{tail[-1]['epoch']}", "median_cm": values[len(values) // 2],
            "range_cm": (values[0], values[-1]), "change_cm": tail[-1]["joints_cm"] - tail[0]["joints_cm"]}


def parse_run(text: str) -> tuple[str, Path, int]:
    if "=" not in text:
        raise SystemExit(f"error: {text}: give LABEL=LOG.csv[@EPOCHS]")
    label, rest = text.split("=", 1)
    path, _, offset = rest.partition("@")
    if not Path(path).is_file():
        raise SystemExit(f"error: {path}: no such log")
    return label, Path(path), int(offset or 0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", help="LABEL=LOG.csv[@EPOCHS]")
    parser.add_argument("--out", type=Path, required=True, help="the plot (PNG)")
    args = parser.parse_args()
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_j, ax_m) = plt.subplots(1, 2, figsize=(11, 4.2))
    for text in args.runs:
        label, path, offset = parse_run(text)
        rows = read_curve(path, offset)
        q = last_quarter(rows)
        cpu = rows[-1]["cpu_hours"]
        print(f"{label}: {len(rows)} epochs (to epoch {rows[-1]['epoch']}), last {rows[-1]['joints_cm']:.2f} cm; "
              f"last quarter (epochs {q['epochs']}) median {q['median_cm']:.2f} cm, range {q['range_cm'][0]:.2f}-"
              f"{q['range_cm'][1]:.2f}, change {q['change_cm']:+.2f} cm"
              + (f"; {cpu:.2f} CPU-hours" if cpu is not None else ""))
        epochs = [r["epoch"] for r in rows]
        ax_j.plot(epochs, [r["joints_cm"] for r in rows], marker="o", ms=3, label=label)
        ax_m.plot(epochs, [100 * r["mask_iou"] for r in rows], marker="o", ms=3, label=label)
    ax_j.set_ylabel("validation joint median, stage 1 (cm)")
    ax_m.set_ylabel("validation mask IoU (%)")
    for ax in (ax_j, ax_m):
        ax.set_xlabel("epoch (300 steps of 16 images)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("validation recordings held out from the training corpus")
    fig.tight_layout()
    args.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = args.out.with_name(args.out.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(args.out)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
