"""What goes into and comes out of the streaming estimator, one tracker frame at a time.

Frames and units: the world frame is the EM source frame of the tracker, which inside the core is
the SMPL y-up frame (y up; the body model's own axes: it faces +z, +x = the subject's left, when
its root rotation is the identity). Metres, radians, seconds. Quaternions are (x, y, z, w).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Sequence

import torch

#: Reasons an estimate can be invalid (``BodyEstimate.reason``); ``"ok"`` for valid estimates.
INVALID_REASONS: tuple[str, ...] = (
    "no_valid_sensors",      # every sensor of the model is missing in this frame
    "no_reference",          # the root-proxy (back) sensor has not been seen since the last reset
    "non_finite",            # NaN/inf in the timestamp or in a reading marked valid
    "bad_rotation",          # a non-unit quaternion or a non-orthonormal rotation marked valid
    "sensor_names",          # unknown/duplicate names, or names that do not match the configuration
    "sensor_count",          # array shapes that do not fit the sensor count
    "timestamp_backwards",   # stamp earlier than the previous accepted frame (frame rejected)
    "timestamp_repeated",    # stamp equal to the previous accepted frame (frame rejected)
    "model_output",          # the network produced NaN/inf (absurd input); the stream is reset
)


@dataclass
class TrackerInput:
    """One frame of the EM tracker.

    Attributes:
        timestamp: acquisition time of the frame, seconds (any monotonic clock).
        positions: ``(S, 3)`` sensor positions in the world (EM source) frame, metres.
        rotations: ``(S, 3, 3)`` rotation matrices (columns = sensor axes in world coordinates) or
            ``(S, 4)`` unit quaternions **(x, y, z, w)**.
        mask: ``(S,)`` bool, True where the sensor delivered a valid reading; None = all valid.
        names: the S sensor names (readable names, reference tags or hardware ids; see
            :mod:`empose_core.sensors.sets`); None = the order configured in the estimator.

    Array-likes (numpy, lists) are accepted; they are converted when the frame is processed.
    """

    timestamp: float
    positions: torch.Tensor
    rotations: torch.Tensor
    mask: torch.Tensor | None = None
    names: Sequence[str] | None = None


@dataclass
class BodyEstimate:
    """The body estimate of one frame, in the world (EM source) frame.

    Attributes:
        stamp: the frame's timestamp (s).
        pose: ``(22, 3)`` axis-angle (rad): the world root orientation (recovered from the deploy
            normalisation frame) and the 21 body joints (local, SMPL order).
        betas: ``(10,)`` shape coefficients of the model's body model.
        joints: ``(22, 3)`` world joint positions, metres.
        joint_orientations: ``(22, 3, 3)`` world (global) joint rotations.
        trans: ``(3,)`` SMPL translation, metres: pelvis = ``J0(betas) + trans`` (root rotates about
            the rest pelvis J0).
        valid: False when no estimate could be made for this frame (see ``reason``); the arrays
            then hold the last valid estimate (or the rest pose at the origin if there was none)
            and are never NaN.
        reason: ``"ok"`` or one of :data:`INVALID_REASONS` (with detail after a colon).
        confidence: heuristic in [0, 1] (see ``docs/streaming.md``): 0 for invalid estimates.
        path: which estimator produced it: ``"lgd_rnn"``, ``"lgd"``, ``"resnet"``, ``"birnn"``,
            ``"two_stage"``, ``"fallback"`` (a fallback's estimate), ``"filled"`` (the model's, with
            missing sensors filled in by a fallback), ``"blend"`` (cross-fade between two of them) or
            ``"none"`` (invalid).
        latency_s: processing time of :meth:`StreamingEstimator.step` for this frame, seconds.
        sensors_valid: ``(M,)`` bool, which of the model's sensors were used (model order).
    """

    stamp: float
    pose: torch.Tensor
    betas: torch.Tensor
    joints: torch.Tensor
    joint_orientations: torch.Tensor
    trans: torch.Tensor
    valid: bool
    reason: str = "ok"
    confidence: float = 0.0
    path: str = "none"
    latency_s: float = 0.0
    sensors_valid: torch.Tensor | None = None

    @property
    def root_orientation(self) -> torch.Tensor:
        """``(3,)`` world root orientation, axis-angle (rad)."""
        return self.pose[0]

    @property
    def pelvis(self) -> torch.Tensor:
        """``(3,)`` world pelvis joint position, metres."""
        return self.joints[0]


@dataclass
class StreamStats:
    """Counters of a :class:`~empose_core.streaming.StreamingEstimator` (since construction).

    Attributes:
        frames: frames passed to ``step`` (accepted or not).
        valid: frames that produced a valid estimate.
        invalid: invalid estimates per reason (``reason`` without its detail).
        rejected_timestamps: rejected frames per cause (``timestamp_backwards``/``_repeated``).
        resets: resets (explicit ``reset()`` calls and gaps longer than ``reset_gap_s``).
        gap_resets: the resets caused by gaps.
        dropped_sensors: sensor readings dropped as bad with ``bad_reading='sensor'``.
        fallback_frames: frames whose estimate came (partly) from the fallback estimator.
        shape_frozen: frames estimated with the frozen/EMA shape (after the warm-up).
    """

    frames: int = 0
    valid: int = 0
    invalid: dict[str, int] = field(default_factory=dict)
    rejected_timestamps: dict[str, int] = field(default_factory=dict)
    resets: int = 0
    gap_resets: int = 0
    dropped_sensors: int = 0
    fallback_frames: int = 0
    shape_frozen: int = 0

    @property
    def invalid_total(self) -> int:
        return sum(self.invalid.values())

    def as_dict(self) -> dict:
        return {"frames": self.frames, "valid": self.valid, "invalid": dict(self.invalid),
                "invalid_total": self.invalid_total, "rejected_timestamps": dict(self.rejected_timestamps),
                "resets": self.resets, "gap_resets": self.gap_resets, "dropped_sensors": self.dropped_sensors,
                "fallback_frames": self.fallback_frames, "shape_frozen": self.shape_frozen}
