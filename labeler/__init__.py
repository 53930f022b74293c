"""armsight labeler: robot models, kinematics, rendering and labelled datasets.

Frame convention, everywhere in armsight: ``T_a_b`` is a 4x4 homogeneous matrix that maps points in
frame b to frame a (``p_a = T_a_b @ p_b``), so ``T_camera_base @ T_base_flange == T_camera_flange``.
Units are metres and radians unless a name says otherwise; ``camera`` is OpenCV's optical frame.
"""

__version__ = "0.1.0"
