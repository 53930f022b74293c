"""Figures and the settings chosen on validation: metrics.py (the paper's metrics, the one mask IoU), validation.py
(the loop's validation and evaluate's), evaluate.py, report.py (plots, report.md), joint_readings.py, and the
tuners (tuning.py: what they share; tune_inference.py, mask_threshold.py, silhouette_gate.py; tune.py runs
them in order); results_doc.py (docs/results.md from the committed JSON). Imports networks, data, inference.
"""
