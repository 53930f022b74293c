"""From an image to a robot: the pipeline per image (pipeline.py: both stages, lifting), PnP and the kinematic
fit (lifting.py), one pose per recording (recording_pose.py) and per fixed camera (fixed_camera.py), the
silhouette alignment (silhouette.py), masks (masks.py), overlays (overlays.py), and the commands' library
sides: predict.py, locate_camera.py. Imports networks and data.
"""
