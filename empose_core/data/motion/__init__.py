"""Procedural human motion for training, evaluation and demos (no registration-gated data needed).

``generate_motion(action, ...) -> MotionClip``: one action of the EM-POSE test protocol
(supplement Tab. 9: arms, arms_fast, calibration, head_and_shoulders, jumping_jacks, lower_body,
lunges, sitting, walking) by a random virtual subject, as SMPL body poses (root + 21 joints,
axis-angle, local to SMPL's T-pose rest) and translation at 60 fps, feet on the ground y = 0
(SMPL frame: y up, facing +z at heading 0, +x = the subject's left), starting and ending with a
T-pose. Joint angles are composed from anatomical channels inside joint limits (:mod:`.limits`,
:mod:`.channels`), keyframes are joined by minimum-jerk / Catmull-Rom curves plus smooth noise
(:mod:`.interpolation`), planted feet are placed exactly by an analytic leg IK (:mod:`.skeleton`)
and the ground contact uses the body model's sole vertices (:mod:`.ground`).

Pipeline: an action planner (:mod:`.actions_upper`, :mod:`.actions_lower`, :mod:`.walking`) strings
segments into a dense :class:`~.plan.MotionPlan` (channels, shoulder elevation/plane, root
orientation, pelvis position, foot targets, contacts); :func:`.realise.add_noise` adds 1-3 deg
smooth noise; the plan is mirrored and turned to the heading; :func:`.realise.realise` solves the
legs, clamps to the limits, composes the rotations and puts the feet on the ground.

Default clip lengths (:data:`DEFAULT_DURATIONS_S`) are the per-participant means of the EM-POSE test
set (supplement Tab. 9): arms 94 s, arms_fast 48, calibration 25, head_and_shoulders 63,
jumping_jacks 13, lower_body 49, lunges 31, sitting 62, walking 56 (441 s in all).
"""
from empose_core.data.motion.channels import (channels_to_pose, clamp_channels, compose_channels,
                                              decompose_channels, joint_angles_within_limits, matrix_to_euler,
                                              mirror_poses, pose_to_channels)
from empose_core.data.motion.generator import (ACTION_NAMES, ACTIONS, DEFAULT_DURATIONS_S, MIN_DURATION_S,
                                               MotionClip, generate_motion)
from empose_core.data.motion.ground import foot_vertex_ids, sole_vertex_ids
from empose_core.data.motion.limits import (CHANNEL_LOWER, CHANNEL_UPPER, JOINT_CHANNELS, LEFT_RIGHT_PAIRS,
                                            JointChannels, channel_index, limits_table)

__all__ = [
    "ACTION_NAMES", "ACTIONS", "CHANNEL_LOWER", "CHANNEL_UPPER", "DEFAULT_DURATIONS_S", "JOINT_CHANNELS",
    "JointChannels", "LEFT_RIGHT_PAIRS", "MIN_DURATION_S", "MotionClip", "channel_index", "channels_to_pose",
    "clamp_channels", "compose_channels", "decompose_channels", "foot_vertex_ids", "generate_motion",
    "joint_angles_within_limits", "limits_table", "matrix_to_euler", "mirror_poses", "pose_to_channels",
    "sole_vertex_ids",
]
