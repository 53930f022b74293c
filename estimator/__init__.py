"""armsight estimator: the multi-objective CNN (mask, robot type, base and joints) and its training.

model.py (MultiObjectiveNet), losses.py (the paper's four losses), data.py (datasets as tensors,
augmentation), train.py (loop, checkpoints, resume, data parallel), distributed.py (torchrun / spawned gloo
processes), transfer.py (freezing, head resizing, feature cache), metrics.py, evaluate.py, report.py (plots,
overlays), predict.py, onnx.py. Reads only labelled datasets (``labeler.dataset``) and projects overlays
with ``labeler.camera``.
"""
