"""Synthetic Kinect-style recordings with known truth (``armsight simulate``)."""
