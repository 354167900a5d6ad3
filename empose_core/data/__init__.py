"""Motion and data sets: the procedural motion generator (:mod:`empose_core.data.motion`), the
EM-POSE and AMASS file formats, resampling, windowed datasets.

Frames and units as everywhere in the core: SMPL frame (y up, facing +z, +x = the subject's left),
metres, radians, seconds.

    from empose_core.data import generate_motion
    clip = generate_motion("walking", duration_s=30, seed=3)   # MotionClip: poses (T, 22, 3), trans (T, 3), ...
"""
from empose_core.data.motion import (ACTION_NAMES, DEFAULT_DURATIONS_S, MotionClip, generate_motion,
                                     joint_angles_within_limits, mirror_poses)

__all__ = ["ACTION_NAMES", "DEFAULT_DURATIONS_S", "MotionClip", "generate_motion", "joint_angles_within_limits",
           "mirror_poses"]
