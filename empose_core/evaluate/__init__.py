"""Evaluation: EM-POSE-protocol metrics (MPJPE, PA-MPJPE, MPJAE), jitter, frame splits and tables.

See docs/metrics.md for the exact definitions, joint sets and units.
"""
from empose_core.evaluate.metrics import (
    BODY_JOINT_NAMES,
    JITTER_JOINTS,
    MPJAE_JOINT_NAMES,
    MPJAE_JOINTS,
    MPJPE_JOINT_NAMES,
    MPJPE_JOINTS,
    PA_FIT_JOINT_NAMES,
    PA_FIT_JOINTS,
    SPLITS,
    PoseErrors,
    concatenate_errors,
    frame_split_mask,
    global_orientations,
    jitter,
    jitter_window_mask,
    joint_angle_errors,
    joint_position_errors,
    pa_joint_position_errors,
    pose_metrics,
    summarise,
)
from empose_core.evaluate.tables import (
    METRIC_KEYS,
    METRIC_UNITS,
    OVERALL_NAME,
    MetricsTable,
    MetricSummary,
    SequenceResult,
    comparison_table,
)

__all__ = [
    "BODY_JOINT_NAMES", "JITTER_JOINTS", "MPJAE_JOINT_NAMES", "MPJAE_JOINTS", "MPJPE_JOINT_NAMES",
    "MPJPE_JOINTS", "PA_FIT_JOINT_NAMES", "PA_FIT_JOINTS", "SPLITS", "PoseErrors",
    "concatenate_errors", "frame_split_mask", "global_orientations", "jitter", "jitter_window_mask",
    "joint_angle_errors", "joint_position_errors", "pa_joint_position_errors", "pose_metrics",
    "summarise", "METRIC_KEYS", "METRIC_UNITS", "OVERALL_NAME", "MetricsTable", "MetricSummary",
    "SequenceResult", "comparison_table",
]
