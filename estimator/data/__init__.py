"""Labelled datasets as tensors (datasets.py), the augmentation that keeps the geometry true (augment.py) and the
robot's appearance (appearance.py), the predict-the-mean baseline and protocol labels (baseline.py), the real
photos' protocol (real.py). Imports the networks only.
"""
