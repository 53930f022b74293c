"""benchmarks/paired_models.py: candidate minus reference paired by recording, and its verdict."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _module():
    spec = importlib.util.spec_from_file_location("paired_models", REPO / "benchmarks" / "paired_models.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _metrics(joints_cm: list[float]) -> dict:
    rows = [{"recording": f"r{k}", "model": {"joint_error_median_cm": v, "base_error_median_cm": v / 2,
                                              "mask_iou": 0.8, "type_accuracy": 1.0}}
            for k, v in enumerate(joints_cm)]
    return {"pipeline": {"kinematic_fit": {"per_recording": rows}}}


def test_a_candidate_better_on_every_recording_is_better_beyond_the_interval_and_noise_is_not():
    pm = _module()
    rng = np.random.default_rng(0)
    ref = list(rng.uniform(15, 25, 20))
    rows = {r["figure"]: r for r in pm.compare([(_metrics([v - 3 for v in ref]), _metrics(ref))])}
    joints = rows["joint median, image only (cm)"]
    assert joints["median_diff"] == -3.0 and joints["candidate_better_on"] == 20
    assert joints["reference_median"] == float(np.median(ref))
    assert joints["candidate_median"] == float(np.median(ref)) - 3
    assert joints["baseline_median"] is None                                  # no baseline in these metrics
    with_baseline = _metrics(ref)
    with_baseline["per_recording"] = [{"recording": f"r{k}", "model": {}, "baseline": {"joint_error_median_cm": 60.0,
                                                                           "type_accuracy": float(k % 2)}}
                                      for k in range(20)]
    rows_b = {r["figure"]: r for r in pm.compare([(_metrics(ref), with_baseline)])}
    assert rows_b["joint median, image only (cm)"]["baseline_median"] == 60.0
    assert rows_b["robot type, the pipeline's"]["baseline_median"] == 0.5      # the mean of 0/1 recordings
    assert joints["verdict"] == "better beyond the interval"
    noisy = list(np.asarray(ref) + rng.normal(0, 2, 20))
    rows = {r["figure"]: r for r in pm.compare([(_metrics(noisy), _metrics(ref))])}
    assert rows["joint median, image only (cm)"]["verdict"] == "inside the interval"
    assert rows["mask IoU, the pipeline's"]["verdict"] == "inside the interval"      # identical masks
    # a recording whose figure is undefined on one side does not enter the pairs
    gap = _metrics(ref)
    gap["pipeline"]["kinematic_fit"]["per_recording"][0]["model"]["joint_error_median_cm"] = None
    rows = {r["figure"]: r for r in pm.compare([(gap, _metrics(ref))])}
    assert rows["joint median, image only (cm)"]["recordings"] == 19
