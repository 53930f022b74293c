"""armsight estimator: the networks (mask, robot type, base and joints) and their training and use.

Two architectures behind one interface (mask logits, joints (B, J, 3) m, base (B, 3) m, type logits):
keypoint_model.py (the default: keypoint heatmaps, scale-free depths, back-projection with the camera's
intrinsics) with keypoint_losses.py, and model.py (the paper's network, ``m18``) with losses.py.
data.py (datasets as tensors, keypoint targets), augment.py (augmentation that keeps the geometry true),
train.py (loop, checkpoints, resume, data parallel), distributed.py, transfer.py (freezing, head resizing,
feature cache), checkpoint.py, pipeline.py (the keypoint arch per image: whole-image stage, crop stage,
kinematic lifting), lifting.py (PnP with joint readings, kinematic fit), joint_readings.py, metrics.py,
evaluate.py, evaluation_report.py (plots, overlays, report.md), predict.py, onnx.py. Reads only labelled datasets
(``labeler.dataset``) and uses ``labeler.camera``, ``labeler.kinematics`` and ``labeler.robots``.
"""
