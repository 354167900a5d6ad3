"""Real-time estimation, one tracker frame at a time (and the same computation offline, batched).

    from empose_core.streaming import StreamingEstimator, TrackerInput
    est = StreamingEstimator("runs/x", calibration="data/0402_offsets.npz")
    out = est.step(TrackerInput(t, positions, quaternions_xyzw, mask, names))   # BodyEstimate
    results = est.run_offline(measurements, timestamps)                       # OfflineResult

Frames and units: world = the EM source frame (SMPL y-up axes inside the core), metres, radians,
seconds; quaternions (x, y, z, w). See docs/streaming.md.
"""
from empose_core.streaming.estimator import (SHAPE_UPDATES, Fallback, OfflineResult, StreamingEstimator)
from empose_core.streaming.fast import LeanModel, LeanRenderer
from empose_core.streaming.types import INVALID_REASONS, BodyEstimate, StreamStats, TrackerInput

__all__ = ["INVALID_REASONS", "BodyEstimate", "StreamStats", "TrackerInput", "StreamingEstimator", "OfflineResult",
           "Fallback", "SHAPE_UPDATES", "LeanModel", "LeanRenderer"]
