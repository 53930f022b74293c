"""The shipped Panda model's held-out figures at other depth weights of the image-only kinematic fit
(``fit_depth_weight``, pipeline.lift): the weights and every other setting of ``calibration_data/models/panda.pt``,
only the weight changed, on the card's held-out Panda corpora (``experiment panda --ship``'s test specs).

``python benchmarks/panda_fit_depth_weight.py --root out/panda_check [--weights 0.3 0.6]
[--out benchmarks/results/image_only_lift/panda_fit_depth_weight_held_out.json]``

The held-out corpora are made in ROOT/corpus/ when missing (keyed by their spec, as ``experiment re-evaluate``
makes them); each weight's copy of the checkpoint lies in ROOT/models/ and its evaluations in ROOT/reports/.
No recording pose is aligned to the masks (image-only figures; about 1 min a recording saved). Prints, per
held-out set, each weight's kinematic-fit joint and base medians beside the card's (measured at 0.3), the
ratio to the first weight's, and the per-recording differences to the first weight (paired: the same recordings).
"""

from __future__ import annotations

import argparse
import json
import shutil
from pathlib import Path

import numpy as np

from armsight.cli.shipped_model import evaluate_stage, headline, make_corpus_stage
from armsight.cli.shipped_transfer import PANDA_MODEL, TRANSFER_SCALES
from armsight.cli.stages import file_key, stage_key
from armsight.estimator.checkpoint import write_model_settings
from armsight.labeler.dataset import atomic_file

ROWS = (("joint_error_median_cm_kinematic_fit", "joints, kinematic fit"),
        ("pipeline_base_error_median_cm_kinematic_fit", "base, kinematic fit"),
        ("joint_error_median_cm_network", "joints, network keypoints"))


def weighted_copy(folder: Path, weight: float) -> Path:
    """The shipped Panda checkpoint copied to ``folder`` with the fit's depth weight set to ``weight``."""
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / f"panda_fit_depth_weight_{weight}.pt"
    shutil.copy2(PANDA_MODEL, path)
    write_model_settings(path, {"fit_depth_weight": float(weight)}, "fit_depth_weight_check",
                         {"weight": float(weight), "from": str(PANDA_MODEL)}, "the fit depth weight")
    return path


def figure(metrics: dict, key: str) -> dict | None:
    value = metrics.get(key)
    return None if value is None else {"median": value["median"], "ci95": value.get("ci95")}


def per_recording(metrics: dict) -> dict[str, float]:
    """Recording -> the kinematic fit's joint median (cm), where it has one."""
    rows = metrics["pipeline"]["kinematic_fit"]["per_recording"]
    return {r["recording"]: r["model"]["joint_error_median_cm"] for r in rows
            if r["model"].get("joint_error_median_cm") is not None}


def paired(first: dict[str, float], other: dict[str, float], resamples: int = 2000) -> dict:
    """Per-recording differences other - first (cm): median, its 95 % bootstrap interval, how many worse."""
    names = sorted(set(first) & set(other))
    d = np.array([other[n] - first[n] for n in names])
    rng = np.random.default_rng(0)
    boot = [float(np.median(rng.choice(d, len(d)))) for _ in range(resamples)]
    return {"recordings": len(names), "median_cm": float(np.median(d)),
            "ci95_cm": [float(v) for v in np.percentile(boot, [2.5, 97.5])], "worse": int((d > 0).sum())}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--root", type=Path, required=True)
    parser.add_argument("--weights", type=float, nargs="+", default=[0.3, 0.6])
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path,
                        default=Path("benchmarks/results/image_only_lift/panda_fit_depth_weight_held_out.json"))
    args = parser.parse_args()
    config = TRANSFER_SCALES["paper"]
    card = json.loads(PANDA_MODEL.with_suffix(".json").read_text())
    result = {"what": "the shipped Panda model's held-out figures (image-only, no alignment to the masks) with "
                      "the kinematic fit's depth weight set to each value; the weights and every other setting "
                      "the same", "model": str(PANDA_MODEL), "model_key": file_key(PANDA_MODEL),
              "command": "python benchmarks/panda_fit_depth_weight.py --root " + str(args.root) + " --weights "
                         + " ".join(str(w) for w in args.weights),
              "held_out": {}}
    copies = {w: weighted_copy(args.root / "models", w) for w in args.weights}
    for label, spec in (("seen", config.test_seen), ("unseen", config.test_unseen)):
        name = "panda_test" if label == "seen" else "panda_test_d455"
        corpus = args.root / "corpus" / name
        corpus_key = make_corpus_stage(spec, corpus, args.workers)
        rows = {"card (0.3, with alignment)": {k: figure(card["held_out"][label], k) for k, _ in ROWS}}
        joints = {}
        for w, path in copies.items():
            report = args.root / "reports" / f"{name}_w{w}"
            metrics = evaluate_stage(path, stage_key({"weights": file_key(path)}), corpus, corpus_key, report,
                                     silhouette=False)
            figures = headline(metrics)
            rows[f"fit_depth_weight {w}"] = {k: figure(figures, k) for k, _ in ROWS}
            rows[f"fit_depth_weight {w}"]["recordings"] = figures.get("recordings")
            joints[w] = per_recording(metrics)
        diffs = {f"fit_depth_weight {w} - {args.weights[0]}": paired(joints[args.weights[0]], joints[w])
                 for w in args.weights[1:]}
        result["held_out"][label] = {**rows, "paired_joint_differences": diffs}
        first = rows[f"fit_depth_weight {args.weights[0]}"]
        print(f"\n{label} ({name}):")
        print("| setting | " + " | ".join(text for _, text in ROWS) + " |")
        print("|---|" + "---|" * len(ROWS))
        for setting, figures in rows.items():
            cells = []
            for key, _ in ROWS:
                f, f0 = figures.get(key), first.get(key)
                cells.append("-" if f is None else f"{f['median']:.2f} cm ({f['median'] / f0['median']:.2f}x)")
            print(f"| {setting} | " + " | ".join(cells) + " |")
        for what, d in diffs.items():
            print(f"{what}, per recording (kinematic-fit joints): median {d['median_cm']:+.2f} cm "
                  f"[{d['ci95_cm'][0]:+.2f}, {d['ci95_cm'][1]:+.2f}], worse on {d['worse']} of {d['recordings']}")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    with atomic_file(args.out) as tmp:
        tmp.write_text(json.dumps(result, indent=1, default=str) + "\n")
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
