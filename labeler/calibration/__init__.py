"""Hand-eye calibration (eye-to-hand: fixed camera, marker on the flange).

targets.py (marker specs, detection, printable targets), handeye.py (OpenCV closed forms), refine.py (gtsam
refinement, outliers, Marginals), quality.py (the verdict, advice, overlays), calibrate.py (the job), planning.py
(plan-poses), depth_check.py (calibrate-check, open3d ICP), synthetic.py (captures with known truth),
result.py (calibration.json).
"""
