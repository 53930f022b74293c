"""Hand-eye calibration: eye-to-hand (a fixed camera, the marker on the flange) and eye-in-hand (the camera on
the flange, the target fixed), one model for both (mount.py).

targets.py (marker specs, detection, printable targets), handeye.py (OpenCV closed forms), refine.py (gtsam
refinement, outliers, Marginals), quality.py (the verdict, advice, overlays), calibrate.py (the job), planning.py
(plan-poses), depth_check.py (calibrate-check, open3d ICP), synthetic.py (captures with known truth),
result.py (calibration.json).
"""
