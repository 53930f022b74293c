"""The networks and their losses: the keypoint network (keypoint_model.py: encoders.py, heatmaps.py, flip.py,
robot_mask.py) with keypoint_losses.py, the paper's multi-objective CNN (m18.py) with losses.py, checkpoints
(checkpoint.py), ONNX export (onnx.py) and the torch device (device.py). Imports nothing else of the estimator.
"""
