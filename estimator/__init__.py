"""armsight estimator: the networks (mask, robot type, base and joints) and their training and use.

By stage, each subpackage importing only those before it (tests/test_layering.py):
networks (architectures, losses, checkpoints) < data (datasets, augmentation, appearance, baseline) <
inference (pipeline, lifting, recording and fixed-camera poses, silhouette alignment, predict) < evaluation
(metrics, validation, evaluate, reports, the validation tuners) < training (config, build, loop, transfer,
distributed) < workflows (demo, experiment, shipped models). Reads only labelled datasets
(``labeler.dataset``) and uses ``labeler.camera``, ``labeler.kinematics`` and ``labeler.robots``.
"""
