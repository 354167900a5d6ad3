"""The real-time estimator: one tracker frame in, one world-frame body estimate out.

:class:`StreamingEstimator` wraps a trained estimator (LGD RNN, LGD, or a causal baseline) for live
use. Per frame (:meth:`StreamingEstimator.step`):

1. **checks**: timestamp (finite, strictly increasing: a frame going backwards or repeating is
   rejected and counted, with one logged warning per cause), sensor names/count, NaN/inf readings,
   non-unit quaternions / non-orthonormal matrices. A bad reading invalidates the frame
   (``bad_reading='frame'``, default) or only that sensor (``'sensor'``).
2. **sensor mapping** by name to the model's sensors: extra sensors are ignored, missing ones are
   invalid for the frame (zero-filled with mask False, as in training).
3. **gap reset**: when more than ``reset_gap_s`` passed since the last frame the model ran on (a
   transmission gap or a stretch of invalid frames), the recurrent state, the normaliser, the shape
   and the held output are reset: the output equals that of a fresh estimator from there on.
4. **deploy normalisation** (the rule of :class:`~empose_core.sensors.normalisation.DeployNormaliser`,
   as the pure function :func:`_deploy_step` of the held reference: origin and heading from the back
   sensor, held while it is missing; frames before the back sensor's first reading since the last
   reset are invalid, reason ``no_reference``).
5. **model**: the LSTM (or per-frame init network) advances one frame with its carried ``(h, c)``
   state, then the N LGD steps run on that frame (:class:`~empose_core.streaming.fast.LeanModel`).
   Invalid frames do not advance the state. With a fill-in fallback (``TwoStageFallback``, mode
   ``'fill'``) the LGD steps also fit the fallback's virtual readings of the missing sensors, at a
   weight below that of a measurement (:mod:`empose_core.models.denoised`).
6. **shape**: for the first ``shape_warmup_s`` seconds of a segment the LGD runs freely (its own
   shape per frame). Then the shape is fixed to the mean final shape over the warm-up frames
   (``shape_update='freeze'``), or follows it slowly (``'ema'``: ``beta = mean_warmup(beta) + d(t)``,
   ``d`` an exponential moving average, time constant ``shape_ema_tau_s``, of the network's initial
   shape estimate ``beta^0(t)`` minus its warm-up mean). The LGD steps then see the fixed shape (and
   its gradient) and their shape update is dropped.
7. **world outputs**: root orientation ``H R_root^n`` and pelvis ``H p^n + o``
   (:func:`~empose_core.sensors.normalisation.deploy_denormalise_targets`), SMPL translation
   ``pelvis - J0(beta)``, world joints and joint orientations.
8. **transitions**: when the set of valid sensors changes, after invalid frames, or when the
   fallback takes over or hands back, the output is cross-faded over ``transition_frames`` frames:
   frame k of the transition moves ``1 / (n - k + 1)`` of the way from the previous output to the
   new estimate (slerp per joint, linear in translation and shape, FK for joints). So the first
   frame after sensors come back jumps at most ``1/n`` of the distance to the new estimate.
9. **confidence** (heuristic): ``c = f * exp(-e_p / 0.05 m) * exp(-e_R / 0.5) * h``, ``f`` = fraction of
   the model's sensors valid, ``e_p`` / ``e_R`` = mean position residual (m) / rotation residual
   ``||R - R^||_F`` of the final LGD estimate over the valid sensors, ``h`` = 0.5 while the back
   sensor is missing (the reference frame and translation are held), else 1; 0 when invalid.

:meth:`StreamingEstimator.run_offline` computes the same results for a whole recording at once
(batched over frames, chunked; same control logic; equal to streaming to float rounding).

Frames and units: world = the EM source frame (SMPL y-up axes), metres, radians, seconds;
quaternions (x, y, z, w).

Speed (one frame at batch 1 is ~1,800 tiny tensor operations around ~34 MB of weight reads for
lgd_rnn_12 with the shape held, ~54 MB in the warm-up): steps 1-3 and 8 run in Python with few operations (one host transfer of the control
flags per frame); steps 4-7 and 9 are one pure tensor function, :meth:`StreamingEstimator._frame`,
which ``compile=True`` compiles with Inductor's C++ wrapper as two graphs, one per shape phase
(warm-up: free shape; then held shape, where the LGD steps evaluate only the pose MLP and read half
the iteration weights), both traced at construction (shape-stable inputs: the frame is mapped to the
12 S_ORDER sensors first, so any sensor count or rotation format reuses them).
"""
from __future__ import annotations

import logging
import math
import os
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch

from empose_core.errors import EmposeError, InputError
from empose_core.rotations import (axis_angle_to_matrix, axis_angle_to_quaternion, matrix_to_axis_angle,
                                   quaternion_slerp, quaternion_to_axis_angle, quaternion_to_matrix)
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.normalisation import deploy_normalise, heading_ok, heading_terms
from empose_core.sensors.offsets import SubjectOffsets
from empose_core.sensors.sets import ROOT_PROXY_SENSOR, SENSOR_NAMES, canonical_sensor_name
from empose_core.streaming.fast import NUM_BODY_JOINTS, RenderResult, _mm33, _mv3
from empose_core.streaming.two_stage import make_lean
from empose_core.streaming.types import BodyEstimate, StreamStats, TrackerInput

logger = logging.getLogger("empose.streaming")

SHAPE_UPDATES = ("freeze", "ema")
BAD_READINGS = ("frame", "sensor")
#: Confidence scales: position residual (m) and rotation residual (Frobenius) of the final estimate.
CONFIDENCE_POSITION_SCALE = 0.05
CONFIDENCE_ROTATION_SCALE = 0.5
CONFIDENCE_HELD_REFERENCE = 0.5
_ROOT = SENSOR_NAMES.index(ROOT_PROXY_SENSOR)
#: Below this horizontal length of the back sensor's forward axis the heading is undefined (held).
MIN_HORIZONTAL = 1e-3

#: A fallback estimator: ``fallback(frame, primary) -> BodyEstimate | None``, called for frames in
#: which some of the model's sensors are missing; ``primary`` is the LGD estimate of the frame. A
#: returned estimate replaces it (cross-faded; ``path='fallback'``). The hook for a two-stage denoiser.
Fallback = Callable[[TrackerInput, BodyEstimate], "BodyEstimate | None"]


# ------------------------------------------------------------------------------------------------
# control logic, shared by streaming and offline


@dataclass
class _Plan:
    kind: str                 # 'rejected' | 'invalid' | 'model'
    reason: str = "ok"
    reset: bool = False       # a gap reset happened before this frame
    segment: int = 0
    warm: bool = True         # shape warm-up frame
    dt: float = 0.0           # seconds since the previous model frame of the segment
    transition: bool = False  # start a cross-fade at this frame
    first: bool = False       # first model frame of its segment


class _Control:
    """Per-frame decisions that depend only on timestamps and validity (not on model outputs)."""

    def __init__(self, reset_gap_s: float, warmup_s: float):
        self.reset_gap_s = reset_gap_s
        self.warmup_s = warmup_s
        self.segment = 0
        self.full_reset()

    def full_reset(self) -> None:
        self.last_stamp: float | None = None
        self.segment_reset()

    def segment_reset(self) -> None:
        self.have_ref = False
        self.last_model_stamp: float | None = None
        self.segment_start: float | None = None
        self.n_model = 0
        self.prev_set: tuple[bool, ...] | None = None
        self.invalid_since = False

    def plan(self, stamp: float, input_reason: str | None, any_valid: bool, back_ok: bool,
             active_set: tuple[bool, ...]) -> _Plan:
        if not math.isfinite(stamp):
            return _Plan("invalid", "non_finite: timestamp", segment=self.segment)
        if self.last_stamp is not None and stamp <= self.last_stamp:
            return _Plan("rejected", "timestamp_backwards" if stamp < self.last_stamp else "timestamp_repeated",
                         segment=self.segment)
        self.last_stamp = stamp
        if input_reason is None and not any_valid:
            input_reason = "no_valid_sensors"
        if input_reason is not None:
            self.invalid_since = True
            return _Plan("invalid", input_reason, segment=self.segment)
        reset = False
        if self.last_model_stamp is not None and stamp - self.last_model_stamp > self.reset_gap_s:
            self.segment_reset()
            self.segment += 1
            reset = True
        if back_ok:
            self.have_ref = True
        if not self.have_ref:
            self.invalid_since = True
            return _Plan("invalid", "no_reference", reset=reset, segment=self.segment)
        first = self.segment_start is None
        if first:
            self.segment_start = stamp
        warm = self.n_model == 0 or (stamp - self.segment_start) < self.warmup_s
        dt = 0.0 if self.last_model_stamp is None else stamp - self.last_model_stamp
        transition = (not first) and (self.invalid_since or active_set != self.prev_set)
        self.prev_set = active_set
        self.invalid_since = False
        self.last_model_stamp = stamp
        self.n_model += 1
        return _Plan("model", "ok", reset=reset, segment=self.segment, warm=warm, dt=dt, transition=transition,
                     first=first)


@dataclass
class _Shape:
    """Shape warm-up accumulators and the fixed/EMA shape of the current segment."""

    sum_beta: torch.Tensor | None = None
    sum_beta0: torch.Tensor | None = None
    count: int = 0
    mean_beta: torch.Tensor | None = None
    mean_beta0: torch.Tensor | None = None
    deviation: torch.Tensor | None = None

    def add_warm(self, beta: torch.Tensor, beta0: torch.Tensor) -> None:
        """Accumulate ``(B, 10)`` final and initial shapes of warm-up frames."""
        sb, sb0 = beta.sum(0), beta0.sum(0)
        self.sum_beta = sb if self.sum_beta is None else self.sum_beta + sb
        self.sum_beta0 = sb0 if self.sum_beta0 is None else self.sum_beta0 + sb0
        self.count += beta.shape[0]

    def freeze(self) -> None:
        if self.mean_beta is None:
            self.mean_beta = self.sum_beta / self.count
            self.mean_beta0 = self.sum_beta0 / self.count
            self.deviation = torch.zeros_like(self.mean_beta)


#: ``R_y(psi) = cos(psi) A + sin(psi) B + e_y e_y^T`` (the heading matrix of heading_from_rotation).
_HEADING_COS = torch.tensor([[1.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
_HEADING_SIN = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
_HEADING_UP = torch.tensor([[0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 0.0]])


class _HeldReference:
    """The held ``deploy`` reference of a stream (the state of
    :class:`~empose_core.sensors.normalisation.DeployNormaliser`, as tensors that the pure per-frame
    function :func:`_deploy_step` takes and returns): the back sensor's last position ``origin (3,)``,
    the last valid heading ``heading (3, 3)`` and ``have`` (``()`` bool, a heading was seen)."""

    def __init__(self, dtype: torch.dtype, device: torch.device):
        self.dtype, self.device = dtype, device
        self.reset()

    def reset(self) -> None:
        """Forget the held reference (the next frames are invalid until the back sensor is seen)."""
        with torch.inference_mode():  # like every tensor made in step(): no recompiles on tensor kind
            self.origin = torch.zeros(3, dtype=self.dtype, device=self.device)
            self.heading = torch.eye(3, dtype=self.dtype, device=self.device)
            self.have = torch.zeros((), dtype=torch.bool, device=self.device)


def _deploy_step(p12: torch.Tensor, r12: torch.Tensor, m12: torch.Tensor, origin: torch.Tensor, heading: torch.Tensor,
                 have: torch.Tensor) -> tuple[torch.Tensor, ...]:
    """One frame of the ``deploy`` normalisation with a held reference: the rule of
    :class:`~empose_core.sensors.normalisation.DeployNormaliser` (and of the batched
    :func:`~empose_core.sensors.normalisation.deploy_normalise`) as a pure tensor function.

    Args:
        p12 ``(12, 3)`` m, r12 ``(12, 3, 3)``, m12 ``(12,)`` bool: one frame in S_ORDER (world frame),
            zero where masked out.
        origin, heading, have: the held reference (:class:`_HeldReference`).
    Returns:
        normalised positions ``(12, 3)`` ``H^T (p - o)`` and rotations ``(12, 3, 3)`` ``H^T R`` (zero
        where the returned mask is False), the mask ``(12,)`` (input mask and a heading seen), the
        frame's origin ``(3,)`` (zero while no heading was seen) and heading ``(3, 3)``, and the new
        held origin, heading, have.
    """
    m = m12[_ROOT]
    p_root = torch.where(m, p12[_ROOT], torch.zeros_like(p12[_ROOT]))
    r_root = torch.where(m, r12[_ROOT], torch.zeros_like(r12[_ROOT]))
    # heading_from_rotation's terms, the matrix as c A + s B + e_y e_y^T instead of a stack
    cos, sin, ok = heading_terms(r_root, MIN_HORIZONTAL)
    h = cos * _HEADING_COS.to(r12) + sin * _HEADING_SIN.to(r12) + _HEADING_UP.to(r12)
    ok = ok & m
    origin = torch.where(m, p_root, origin)
    heading = torch.where(ok, h, heading)
    have = have | ok
    o = torch.where(have, origin, torch.zeros_like(origin))
    mn = m12 & have
    # H^T v and H^T R as broadcast sums over the 3 rows of H (no batched matmul of 3x3 blocks)
    pn = ((p12 - o)[:, :, None] * heading).sum(-2)
    rn = (heading[:, :, None] * r12[:, :, None, :]).sum(1)
    pn = torch.where(mn[:, None], pn, torch.zeros_like(pn))
    rn = torch.where(mn[:, None, None], rn, torch.zeros_like(rn))
    return pn, rn, mn, o, heading, origin, heading, have


@dataclass
class _Context:
    """Everything a stream carries between frames."""

    control: _Control
    normaliser: _HeldReference
    state: Any = None
    shape: _Shape = field(default_factory=_Shape)
    last: dict | None = None          # previous returned output (rows of 1), for holding and cross-fades
    transition_left: int = 0
    rendered: tuple | None = None     # (positions (M, 3), rotations (M, 3, 3)): the last model frame's final
    #                                   sensors, normalised (for a fill-in consumer: fill_readings)


@dataclass
class OfflineResult:
    """:meth:`StreamingEstimator.run_offline` output for T frames (world frame, as :class:`BodyEstimate`).

    Attributes:
        stamps ``(T,)`` s; pose ``(T, 22, 3)``; betas ``(T, 10)``; joints ``(T, 22, 3)`` m;
        joint_orientations ``(T, 22, 3, 3)``; trans ``(T, 3)`` m; valid ``(T,)`` bool;
        confidence ``(T,)``; reasons (T strings); paths (T strings); stats (the stream counters);
        seconds (wall time of the run).
    """

    stamps: torch.Tensor
    pose: torch.Tensor
    betas: torch.Tensor
    joints: torch.Tensor
    joint_orientations: torch.Tensor
    trans: torch.Tensor
    valid: torch.Tensor
    confidence: torch.Tensor
    reasons: list[str]
    paths: list[str]
    stats: StreamStats
    seconds: float = 0.0

    def __len__(self) -> int:
        return len(self.reasons)

    def estimate(self, t: int) -> BodyEstimate:
        """Frame ``t`` as a :class:`BodyEstimate` (``latency_s`` = 0)."""
        return BodyEstimate(float(self.stamps[t]), self.pose[t], self.betas[t], self.joints[t],
                            self.joint_orientations[t], self.trans[t], bool(self.valid[t]), self.reasons[t],
                            float(self.confidence[t]), self.paths[t], 0.0)


# ------------------------------------------------------------------------------------------------


class StreamingEstimator:
    """Frame-by-frame body estimation from EM trackers (module docstring).

    Args:
        model: a checkpoint directory / run directory / shipped checkpoint name (loaded with
            :func:`~empose_core.models.checkpoint.load_checkpoint`) or an
            :class:`~empose_core.models.estimator.Estimator` (used as is, in eval semantics; moved to
            ``device``). The model must use ``deploy`` normalisation; LGD RNN, LGD, ResNet and causal
            BiRNN models are accepted (a bidirectional BiRNN is refused: it needs future frames).
        calibration: the subject's offsets: an EM-POSE ``<subject>_offsets.npz`` path, a
            :class:`~empose_core.sensors.offsets.SubjectOffsets`, or None (sensors on the skin: zero
            translation, identity rotation). The mean offsets are given to the renderer.
        sensors: the sensor names of incoming frames in their order (names or aliases); frames
            that carry their own ``names`` are mapped by those. None: frames must carry names, or
            hold 12 sensors (S_ORDER) or exactly the model's sensors (model order).
        device: torch device of the model ('cpu', 'cuda').
        threads: torch intra-op threads inside :meth:`step` / :meth:`run_offline` (restored after
            each call); None = leave torch's setting alone.
        shape_warmup_s: seconds of free shape estimation at the start of each segment (``inf``:
            never fix the shape; each frame uses its own LGD shape).
        shape_update: 'freeze' (default) or 'ema' (see the module docstring).
        shape_ema_tau_s: time constant of the 'ema' update, seconds.
        reset_gap_s: a gap longer than this (s) since the last frame the model ran on resets the stream.
        transition_frames: frames of a cross-fade (0 or 1: none).
        bad_reading: 'frame' (a NaN/inf or non-unit-rotation reading marked valid invalidates the
            frame) or 'sensor' (only that sensor is dropped; counted in ``stats.dropped_sensors``).
        fallback: optional :data:`Fallback` hook used while sensors are missing.
        quaternion_tol: allowed ``| |q| - 1 |`` for input quaternions.
        rotation_tol: allowed ``max |R^T R - I|`` for input rotation matrices (det must be > 0).
        dtype: the model's float dtype (float32 default; float64 for checks).
        compile: compile the per-frame core (normalisation, model, world outputs) with ``torch.compile``
            at construction, one graph per shape phase, Inductor's C++ wrapper (:attr:`COMPILE_OPTIONS`; needs a C++
            compiler; takes minutes on a small CPU, cached on disk by torch afterwards; falls back to
            the Python wrapper, then to eager execution with a warning). About 2x lower per-frame
            latency on a 2-core CPU (docs/benchmarks.md). ``run_offline`` is always eager (batched,
            the overhead is amortised).
        weights: ``'float32'`` (the network as trained; equals offline evaluation) or ``'int8'``: the
            LSTM and LGD MLP matrices as weight-only int8 (:mod:`empose_core.streaming.int8`; CPU,
            LGD models and the two-stage model), which reads a quarter of the weight bytes per frame;
            the pose changes slightly (docs/streaming.md gives the measured difference).
            ``run_offline`` uses the same weights.
    Raises:
        InputError: structurally wrong configuration (unknown/duplicate sensor names, no back
            sensor among ``sensors``, a model that cannot stream, bad options); ModelFileError /
            DataFileError from loading the model or the calibration file.
    """

    def __init__(self, model, calibration=None, sensors: Sequence[str] | None = None, device: str | torch.device = "cpu",
                 threads: int | None = 1, shape_warmup_s: float = 2.0, shape_update: str = "freeze",
                 shape_ema_tau_s: float = 30.0, reset_gap_s: float = 0.5, transition_frames: int = 4,
                 bad_reading: str = "frame", fallback: Fallback | None = None, quaternion_tol: float = 1e-3,
                 rotation_tol: float = 1e-3, dtype: torch.dtype = torch.float32, compile: bool = False,
                 weights: str = "float32"):
        from empose_core.models.estimator import Estimator

        if shape_update not in SHAPE_UPDATES:
            raise InputError(f"shape_update must be one of {list(SHAPE_UPDATES)}, got {shape_update!r}")
        if bad_reading not in BAD_READINGS:
            raise InputError(f"bad_reading must be one of {list(BAD_READINGS)}, got {bad_reading!r}")
        for name, v in (("shape_warmup_s", shape_warmup_s), ("reset_gap_s", reset_gap_s),
                        ("shape_ema_tau_s", shape_ema_tau_s)):
            if not isinstance(v, (int, float)) or math.isnan(v) or v < 0:
                raise InputError(f"{name} must be a non-negative number of seconds, got {v!r}")
        if shape_ema_tau_s <= 0:
            raise InputError(f"shape_ema_tau_s must be positive, got {shape_ema_tau_s}")
        if not isinstance(transition_frames, int) or transition_frames < 0:
            raise InputError(f"transition_frames must be a non-negative integer, got {transition_frames!r}")
        if threads is not None and (not isinstance(threads, int) or threads < 1):
            raise InputError(f"threads must be a positive integer or None, got {threads!r}")
        self.device = torch.device(device)
        self.dtype = dtype
        self.threads = threads
        if isinstance(model, Estimator):
            est = model.to(device=self.device, dtype=dtype)
            self.model_source = "estimator"
        elif isinstance(model, (str, os.PathLike)):
            from empose_core.models.checkpoint import load_checkpoint

            est, _ = load_checkpoint(model, device=self.device)
            est = est.to(dtype=dtype)
            self.model_source = str(model)
        else:
            raise InputError(f"model must be a checkpoint path/name or an Estimator, got {type(model).__name__}")
        est.eval()
        self.estimator = est
        self.offsets = self._load_calibration(calibration)
        with torch.no_grad():
            self.lean = make_lean(est, self.offsets[0], self.offsets[1], weights=weights)
        self.weights = weights
        self.kind = est.cfg.kind
        self.model_sensors = tuple(SENSOR_NAMES[i] for i in est.active)
        self.active = torch.tensor(est.active, dtype=torch.long, device=self.device)
        self.sensors = self._configured_sensors(sensors)
        self.shape_warmup_s = float(shape_warmup_s)
        self.shape_update = shape_update
        self.shape_ema_tau_s = float(shape_ema_tau_s)
        self.reset_gap_s = float(reset_gap_s)
        self.transition_frames = transition_frames
        self.bad_reading = bad_reading
        self.fallback = fallback
        # a fill-in fallback (fill_readings) adds the fill-in to the per-frame core; fixed here, so that a
        # compiled core is traced with it (a plain stream keeps the core without those operations)
        self._fill_in = callable(getattr(fallback, "fill_readings", None))
        self.quaternion_tol = float(quaternion_tol)
        self.rotation_tol = float(rotation_tol)
        self.stats = StreamStats()
        self._warned: set[str] = set()
        self._maps: dict[tuple[str, ...], tuple[torch.Tensor | None, str | None, torch.Tensor | None]] = {}
        with torch.inference_mode():
            self._eye3 = torch.eye(3, dtype=dtype, device=self.device)
            self._unit_quaternion = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device=self.device)
            self._no_reading = torch.zeros((), dtype=dtype, device=self.device)
        with torch.no_grad():
            self._rest = self._rest_output()
        self._ctx = self._new_context()
        f = dict(dtype=dtype, device=self.device)
        with torch.inference_mode():  # like every tensor made in step(): no recompiles on tensor kind
            # three distinct tensors: passing one tensor three times would make torch.compile specialise
            # the graph on that aliasing and compile a second graph for the frames after the warm-up
            self._zero_shape = tuple(torch.zeros(1, 10, **f) for _ in range(3))
            self._zero_rate = torch.zeros((), **f)
            # no fill-in (distinct tensors, as above): readings, their availability, weight 0
            self._no_fill = (torch.zeros(12, 3, **f), torch.zeros(12, 3, 3, **f),
                             torch.zeros(12, dtype=torch.bool, device=self.device), torch.zeros((), **f))
            self._zero_state = None
            if self.lean.recurrent:
                lstm = self.lean.lstm.module if self.lean.lstm is not None else est.net.rnn
                z = torch.zeros(lstm.num_layers, 1, lstm.hidden_size, **f)
                self._zero_state = (z, z.clone())
        self._core = None
        self.compiled = False
        self.compile_options: dict | None = None  # the COMPILE_OPTIONS entry that compiled
        self.compile_seconds = 0.0
        if compile:
            self._compile()

    #: Inductor options tried in turn by ``compile=True``: the C++ wrapper first (the per-frame graph
    #: makes ~100 kernel and library calls and ~400 buffer/view allocations; doing that from generated
    #: C++ instead of Python saved ~0.4 ms per frame on a 2-core CPU), then the default Python wrapper.
    COMPILE_OPTIONS: tuple[dict, ...] = ({"cpp_wrapper": True}, {})

    def _compile(self) -> None:
        """torch.compile the per-frame core and run it on a few frames (minutes on a small CPU); on failure
        (no C++ compiler, unsupported op) log a warning and stay eager."""
        t0 = time.perf_counter()
        old = torch.get_num_threads()
        if self.threads is not None:
            torch.set_num_threads(self.threads)
        try:
            errors = []
            for options in self.COMPILE_OPTIONS:
                try:
                    self._compile_with(options)
                    self.compiled = True
                    self.compile_options = dict(options)
                    break
                except Exception as exc:  # noqa: BLE001 - any compiler failure: try the next, or stay eager
                    errors.append(f"{type(exc).__name__}: {exc}")
                    logger.info("compile=True: torch.compile with options %s failed (%s: %s)", options,
                                type(exc).__name__, exc)
                    self._core = None
                finally:
                    self._ctx = self._new_context()
                    self.stats = StreamStats()
            if not self.compiled:
                logger.warning("compile=True: torch.compile failed (%s); running eagerly", "; ".join(errors))
        finally:
            torch.set_num_threads(old)
        self.compile_seconds = time.perf_counter() - t0

    def _compile_with(self, options: dict) -> None:
        self._core = torch.compile(self._frame, dynamic=False, fullgraph=True, options=dict(options))
        # run the real per-frame path over the warm-up and past it (both shape phases, a carried
        # state), so that no frame of a live stream triggers a (re)compilation
        with torch.inference_mode():
            r = self.lean.renderer.render(torch.zeros(1, 66, dtype=self.dtype, device=self.device),
                                          torch.zeros(1, 10, dtype=self.dtype, device=self.device))
        dt = min(0.25, 0.5 * self.reset_gap_s) if self.reset_gap_s > 0 else 0.0
        n = 3 if not math.isfinite(self.shape_warmup_s) or dt <= 0 else int(self.shape_warmup_s / dt) + 3
        fallback, self.fallback = self.fallback, None  # the warm-up frames must not reach a stateful fallback
        try:
            for i in range(n):
                self.step(TrackerInput(i * max(dt, 1e-3), r.positions[0], r.rotations[0], None, self.model_sensors))
        finally:
            self.fallback = fallback

    # -- configuration ------------------------------------------------------------------------------
    def _load_calibration(self, calibration) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        if calibration is None:
            return None, None
        if isinstance(calibration, (str, os.PathLike)):
            calibration = SubjectOffsets.from_npz(calibration)
        if not isinstance(calibration, SubjectOffsets):
            raise InputError(f"calibration must be an offsets .npz path, a SubjectOffsets or None, got "
                             f"{type(calibration).__name__}")
        t = torch.zeros(12, 3, dtype=torch.float64)
        r = torch.eye(3, dtype=torch.float64).repeat(12, 1, 1)
        names = [canonical_sensor_name(n, what="calibration sensor name") for n in calibration.names]
        for row, n in enumerate(names):
            t[SENSOR_NAMES.index(n)] = calibration.means[row].double().cpu()
            r[SENSOR_NAMES.index(n)] = calibration.r[row].double().cpu()
        missing = [n for n in (SENSOR_NAMES[i] for i in self.estimator.active) if n not in names]
        if missing:
            raise InputError(f"calibration of subject {calibration.subject!r} has no offsets for the model's "
                             f"sensors {missing}")
        return t, r

    def set_calibration(self, calibration) -> None:
        """Use another subject's offsets from the next frame on (path, SubjectOffsets or None)."""
        self.offsets = self._load_calibration(calibration)
        with torch.no_grad():
            self.lean.set_offsets(*self.offsets)
            self._rest = self._rest_output()
        if hasattr(self.fallback, "set_calibration"):
            self.fallback.set_calibration(calibration)

    def _configured_sensors(self, sensors) -> tuple[str, ...] | None:
        if sensors is None:
            return None
        if isinstance(sensors, str):
            sensors = [s for s in sensors.split(",") if s.strip()]
        names = tuple(canonical_sensor_name(s, what="sensors entry") for s in sensors)
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"sensors lists {dup} more than once")
        if ROOT_PROXY_SENSOR not in names:
            raise InputError(f"sensors {list(sensors)} lack the root-proxy sensor {ROOT_PROXY_SENSOR!r}: the "
                             "deploy normalisation (reference frame, translation) needs it")
        missing = [n for n in self.model_sensors if n not in names]
        if missing:
            logger.warning("sensors: the model uses %s, which the configured tracker does not provide; they "
                           "are treated as missing in every frame", missing)
        return names

    def _mapping(self, names: Sequence[str] | None, count: int) -> tuple[torch.Tensor | None, str | None]:
        """Index into the 12 (S_ORDER) for each incoming sensor, or an invalid reason."""
        idx, reason, _ = self._mapping_entry(names, count)
        return idx, reason

    def _mapping_entry(self, names: Sequence[str] | None, count: int):
        """:meth:`_mapping` and the device index for :meth:`_prepare` (None: the 12 sensors in S_ORDER)."""
        if names is None:
            if self.sensors is not None:
                key = self.sensors
            elif count == 12:
                key = SENSOR_NAMES
            elif count == len(self.model_sensors):
                key = self.model_sensors
            else:
                return None, (f"sensor_count: {count} unnamed sensors; expected 12 (S_ORDER), the model's "
                              f"{len(self.model_sensors)}, or names (configure sensors=...)"), None
        else:
            key = tuple(str(n) for n in names)
        hit = self._maps.get(key)
        if hit is not None:
            return hit
        reason = None
        idx = None
        canon = []
        for n in key:
            try:
                canon.append(canonical_sensor_name(n))
            except EmposeError:
                reason = f"sensor_names: unknown sensor name {n!r}"
                break
        if reason is None:
            dup = sorted({n for n in canon if canon.count(n) > 1})
            if dup:
                reason = f"sensor_names: {dup} given more than once"
            elif names is not None and self.sensors is not None and set(canon) != set(self.sensors):
                reason = (f"sensor_names: frame has {sorted(canon)}, the estimator was configured with "
                          f"{sorted(self.sensors)}")
            else:
                idx = torch.tensor([SENSOR_NAMES.index(n) for n in canon], dtype=torch.long)
        if len(key) != count and reason is None:
            reason = f"sensor_count: {len(key)} names for {count} sensors"
            idx = None
        scatter = None
        if idx is not None and not (idx.shape[0] == 12 and bool((idx == torch.arange(12)).all())):
            scatter = idx.to(self.device)
        entry = (idx, reason, scatter)
        if len(self._maps) < 64:
            self._maps[key] = entry
        return entry

    # -- input conversion and checks (batched over frames) -----------------------------------------
    def _as_tensor(self, x) -> torch.Tensor:
        return torch.as_tensor(x).to(device=self.device, dtype=self.dtype)

    def _check_readings(self, pos: torch.Tensor, rot: torch.Tensor, mask: torch.Tensor):
        """``pos (..., S, 3)``, ``rot (..., S, 3, 3)`` or ``(..., S, 4)`` (x, y, z, w), ``mask (..., S)`` ->
        rotation matrices, non-finite ``(..., S)`` and bad-rotation ``(..., S)`` flags (masked-in only).

        Non-finite matrices are returned as they are: callers drop every flagged or masked-out reading
        (:meth:`_to12` zero-fills them)."""
        quat = rot.shape[-1] == 4
        finite = torch.isfinite(torch.cat([pos, rot if quat else rot.flatten(-2)], -1)).all(-1)
        if quat:
            n = rot.norm(dim=-1)
            bad_rot = (n - 1.0).abs() > self.quaternion_tol
            mats = quaternion_to_matrix(torch.where((finite & ~bad_rot)[..., None], rot, self._unit_quaternion))
        else:
            ortho = (rot.transpose(-1, -2) @ rot - self._eye3).abs().flatten(-2).amax(-1)  # max |R^T R - I|
            det = (torch.linalg.cross(rot[..., :, 0], rot[..., :, 1], dim=-1) * rot[..., :, 2]).sum(-1)
            bad_rot = (ortho > self.rotation_tol) | (det <= 0)
            mats = rot
        return mats, ~finite & mask, bad_rot & finite & mask

    # -- outputs ------------------------------------------------------------------------------------
    def _rest_output(self) -> dict:
        """The rest pose at the origin (rows of 1): what invalid frames show before any estimate."""
        z = torch.zeros(1, 66, dtype=self.dtype, device=self.device)
        b = torch.zeros(1, 10, dtype=self.dtype, device=self.device)
        return self._fk_output(z.view(1, NUM_BODY_JOINTS, 3), b, torch.zeros(1, 3, dtype=self.dtype,
                                                                            device=self.device),
                               torch.zeros(1, dtype=self.dtype, device=self.device))

    def _fk_output(self, pose: torch.Tensor, betas: torch.Tensor, trans: torch.Tensor, conf: torch.Tensor) -> dict:
        """World outputs of world poses ``(B, 22, 3)``, betas ``(B, 10)``, trans ``(B, 3)``."""
        r = self.lean.renderer
        jr = r.joint_template + (betas @ r.joint_shapedirs).view(-1, NUM_BODY_JOINTS, 3)
        g, x, _, _ = r.forward_kinematics(axis_angle_to_matrix(pose), jr)
        return {"pose": pose, "betas": betas, "joints": x + trans[:, None], "joint_orientations": g,
                "trans": trans, "confidence": conf}

    def _world(self, theta: torch.Tensor, beta: torch.Tensor, fin: RenderResult, origin: torch.Tensor,
               heading: torch.Tensor, mask: torch.Tensor, back_valid: torch.Tensor) -> dict:
        """World outputs of B model rows (module docstring, steps 7 and 9)."""
        b = theta.shape[0]
        # deploy_denormalise_targets and NormalisationFrame.points/rotations_to_world (x = H x^n + o,
        # R = H R^n), with the 3x3 products as broadcast sums (no batched matmul of 3x3 blocks)
        h = heading[:, None]
        joints = _mv3(h, fin.joints - fin.reference[:, None]) + origin[:, None]
        orient = _mm33(h, fin.joint_rotations)
        pelvis_w = joints[:, 0]
        pose = torch.cat([matrix_to_axis_angle(orient[:, 0])[:, None], theta.view(b, NUM_BODY_JOINTS, 3)[:, 1:]], 1)
        mk = mask.to(theta.dtype)
        nv = mk.sum(-1)
        frac = nv / mask.shape[-1]
        e_p = (fin.pos_residual * mk).sum(-1) / nv.clamp_min(1)
        e_r = (fin.rot_residual * mk).sum(-1) / nv.clamp_min(1)
        conf = frac * torch.exp(-e_p / CONFIDENCE_POSITION_SCALE - e_r / CONFIDENCE_ROTATION_SCALE)
        conf = conf * torch.where(back_valid, 1.0, CONFIDENCE_HELD_REFERENCE).to(conf.dtype)
        return {"pose": pose, "betas": beta, "joints": joints, "joint_orientations": orient,
                "trans": pelvis_w - fin.rest_pelvis, "confidence": conf.clamp(0.0, 1.0)}

    def _blend(self, prev: dict, new: dict, w: float) -> dict:
        """Move ``w`` of the way from ``prev`` to ``new`` (rows of 1): slerp per joint, lerp, then FK."""
        q0 = axis_angle_to_quaternion(prev["pose"])
        q1 = axis_angle_to_quaternion(new["pose"])
        pose = quaternion_to_axis_angle(quaternion_slerp(q0, q1, w))
        betas = prev["betas"] + w * (new["betas"] - prev["betas"])
        trans = prev["trans"] + w * (new["trans"] - prev["trans"])
        conf = prev["confidence"] + w * (new["confidence"] - prev["confidence"])
        return self._fk_output(pose, betas, trans, conf)

    def _estimate(self, out: dict, stamp: float, valid: bool, reason: str, path: str, latency: float,
                  sensors_valid: torch.Tensor | None = None) -> BodyEstimate:
        def cpu(k):
            v = out[k][0]
            return v if (v.dtype == torch.float32 and v.device.type == "cpu") else v.to("cpu", torch.float32)

        conf = float(out["confidence"][0]) if valid else 0.0
        return BodyEstimate(stamp, cpu("pose"), cpu("betas"), cpu("joints"), cpu("joint_orientations"), cpu("trans"),
                            valid, reason, conf, path if valid else "none", latency, sensors_valid)

    # -- streaming ------------------------------------------------------------------------------------
    def _new_context(self) -> _Context:
        return _Context(_Control(self.reset_gap_s, self.shape_warmup_s), _HeldReference(self.dtype, self.device))

    def reset(self) -> None:
        """Forget everything about the stream (state, normaliser, shape, timestamps, held output)."""
        self._ctx = self._new_context()
        self.stats.resets += 1
        if hasattr(self.fallback, "reset"):
            self.fallback.reset()

    def _warn_once(self, cause: str, message: str) -> None:
        if cause not in self._warned:
            self._warned.add(cause)
            logger.warning("%s (further occurrences are only counted in .stats)", message)

    def _count(self, stats: StreamStats, plan: _Plan, warn: bool) -> None:
        stats.frames += 1
        if plan.reset:
            stats.resets += 1
            stats.gap_resets += 1
        if plan.kind == "rejected":
            stats.rejected_timestamps[plan.reason] = stats.rejected_timestamps.get(plan.reason, 0) + 1
            if warn:
                self._warn_once(plan.reason, f"frame rejected: {plan.reason.replace('_', ' ')}")
        elif plan.kind == "invalid":
            key = plan.reason.split(":")[0]
            stats.invalid[key] = stats.invalid.get(key, 0) + 1
            if warn and key not in ("no_reference",):
                self._warn_once("invalid:" + key, f"invalid frame: {plan.reason}")
        else:
            stats.valid += 1
            if not plan.warm:
                stats.shape_frozen += 1

    def _prepare(self, frame: TrackerInput):
        """Frame -> (stamp, 12-sensor arrays ``p12 (12, 3)``, ``r12 (12, 3, 3)``, ``m12 (12,)`` (S_ORDER, zero
        where masked out) or None, input reason or None, dropped count, and the control flags
        ``(back sensor usable for the heading, the model sensors' validity tuple)`` or None).

        The single-frame counterpart of :meth:`_to12` and :meth:`_flags` (same rules, fewer operations;
        the flags come back in one host transfer)."""
        try:
            stamp = float(frame.timestamp)
        except (TypeError, ValueError):
            stamp = float("nan")
        try:
            pos = self._as_tensor(frame.positions)
            rot = self._as_tensor(frame.rotations)
            s = pos.shape[0] if pos.dim() == 2 else -1
            mask = (torch.ones(max(s, 0), dtype=torch.bool, device=self.device) if frame.mask is None
                    else torch.as_tensor(frame.mask).to(device=self.device).bool())
        except (TypeError, ValueError, RuntimeError) as exc:
            return stamp, None, f"sensor_count: unreadable arrays ({type(exc).__name__})", 0, None
        if pos.dim() != 2 or pos.shape[-1] != 3 or rot.shape[:1] != pos.shape[:1] or \
                rot.shape[1:] not in ((3, 3), (4,)) or mask.shape != pos.shape[:1]:
            return stamp, None, (f"sensor_count: positions {tuple(pos.shape)}, rotations {tuple(rot.shape)}, mask "
                                 f"{tuple(mask.shape)} do not fit (S, 3), (S, 3, 3) or (S, 4), (S,)"), 0, None
        _, reason, scatter = self._mapping_entry(frame.names, pos.shape[0])
        if reason is not None:
            return stamp, None, reason, 0, None
        mats, nonfinite, badrot = self._check_readings(pos, rot, mask)
        bad = nonfinite | badrot
        ok = mask & ~bad
        pos = torch.where(ok[:, None], pos, self._no_reading)
        mats = torch.where(ok[:, None, None], mats, self._no_reading)
        if scatter is None:  # the 12 sensors in S_ORDER (contiguous: the compiled graph is traced for that)
            p12, r12, m12 = pos.contiguous(), mats.contiguous(), ok.contiguous()
        else:
            p12 = torch.zeros(12, 3, dtype=self.dtype, device=self.device).index_copy_(0, scatter, pos)
            r12 = torch.zeros(12, 3, 3, dtype=self.dtype, device=self.device).index_copy_(0, scatter, mats)
            m12 = torch.zeros(12, dtype=torch.bool, device=self.device).index_copy_(0, scatter, ok)
        back_ok = heading_ok(r12[_ROOT], MIN_HORIZONTAL) & m12[_ROOT]
        flags = torch.cat([torch.stack([nonfinite.any(), badrot.any(), back_ok]), m12.index_select(0, self.active)])
        nf, br, back, *act = flags.tolist()
        reason = None
        dropped = 0
        if self.bad_reading == "frame":
            if nf:
                reason = "non_finite: NaN/inf in a reading marked valid"
            elif br:
                reason = "bad_rotation: non-unit quaternion or non-orthonormal rotation marked valid"
        elif nf or br:
            dropped = int(bad.sum())
        return stamp, (p12, r12, m12), reason, dropped, (back, tuple(act))

    def _to12(self, pos, mats, mask, nonfinite, badrot, idx):
        """Incoming ``(T, S, ...)`` -> 12-sensor arrays; per-frame input reasons and dropped counts."""
        t = pos.shape[0]
        reasons: list[str | None] = [None] * t
        bad = nonfinite | badrot
        if self.bad_reading == "frame":
            nf, br = nonfinite.any(-1).tolist(), badrot.any(-1).tolist()
            for i in range(t):
                if nf[i]:
                    reasons[i] = "non_finite: NaN/inf in a reading marked valid"
                elif br[i]:
                    reasons[i] = "bad_rotation: non-unit quaternion or non-orthonormal rotation marked valid"
            dropped = torch.zeros(t, dtype=torch.long)
        else:
            dropped = bad.sum(-1).cpu()
        mask = mask & ~bad
        idx = idx.to(self.device)
        p12 = torch.zeros(t, 12, 3, dtype=self.dtype, device=self.device)
        r12 = torch.zeros(t, 12, 3, 3, dtype=self.dtype, device=self.device)
        m12 = torch.zeros(t, 12, dtype=torch.bool, device=self.device)
        ok = mask[..., None]
        p12[:, idx] = torch.where(ok, pos, torch.zeros((), dtype=self.dtype, device=self.device))
        r12[:, idx] = torch.where(ok[..., None], mats, torch.zeros((), dtype=self.dtype, device=self.device))
        m12[:, idx] = mask
        return (p12, r12, m12), reasons, dropped

    def _flags(self, arrays):
        """Per-frame (any model sensor valid, back sensor usable for the heading, active mask rows)."""
        p12, r12, m12 = arrays
        act = m12.index_select(1, self.active)
        back_ok = heading_ok(r12[:, _ROOT], MIN_HORIZONTAL) & m12[:, _ROOT]
        return act.any(-1), back_ok, act

    def step(self, frame: TrackerInput) -> BodyEstimate:
        """Estimate the body for one frame (never raises for bad frame content; see the module docstring)."""
        t0 = time.perf_counter()
        old = torch.get_num_threads()
        if self.threads is not None and old != self.threads:
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                est = self._step(frame, t0)
        finally:
            if self.threads is not None and old != self.threads:
                torch.set_num_threads(old)
        est.latency_s = time.perf_counter() - t0
        return est

    def _step(self, frame: TrackerInput, t0: float) -> BodyEstimate:
        ctx = self._ctx
        observe = getattr(self.fallback, "observe", None)
        if observe is not None:  # a stateful fallback (TwoStageFallback) sees every frame
            try:
                observe(frame)
            except Exception as exc:  # noqa: BLE001 - a failing hook must not stop the stream
                self._warn_once("fallback_error", f"fallback estimator failed ({type(exc).__name__}: {exc}); "
                                "using the model's estimate")
        stamp, arrays, reason, dropped, flags = self._prepare(frame)
        self.stats.dropped_sensors += dropped
        if flags is not None:
            back_ok, act_set = flags
            any_valid = any(act_set)
        else:
            any_valid, back_ok, act_set = False, False, ()
        plan = ctx.control.plan(stamp, reason, any_valid, back_ok, act_set)
        if plan.reset:
            self._segment_reset(ctx)
        self._count(self.stats, plan, warn=True)
        if plan.kind != "model":
            held = ctx.last if ctx.last is not None else self._rest
            if plan.kind == "invalid":
                ctx.transition_left = 0
            return self._estimate(held, stamp, False, plan.reason, "none", 0.0)
        fill = self._fill_for(frame)
        out, mask, finite, filled = self._run_rows(arrays, ctx, plan, fill)
        if not finite:
            # a diverged network (absurd input): never return NaN; the state may be poisoned, so reset
            self.stats.valid -= 1
            self.stats.shape_frozen -= 0 if plan.warm else 1
            self.stats.invalid["model_output"] = self.stats.invalid.get("model_output", 0) + 1
            self._warn_once("invalid:model_output", "invalid frame: non-finite model output (stream reset)")
            held = ctx.last if ctx.last is not None else self._rest
            ctx.control.segment_reset()
            ctx.control.segment += 1
            self._segment_reset(ctx)
            return self._estimate(held, stamp, False, "model_output: non-finite network output", "none", 0.0)
        path = self.kind
        if filled:
            self.stats.fallback_frames += 1
            path = "filled"
        elif self.fallback is not None and not bool(mask.all()):
            primary = self._estimate(out, stamp, True, "ok", path, 0.0, mask[0].cpu())
            try:
                alt = self.fallback(frame, primary)
                if alt is not None:
                    alt_out = {"pose": self._as_tensor(alt.pose).reshape(1, NUM_BODY_JOINTS, 3),
                               "betas": self._as_tensor(alt.betas).reshape(1, 10),
                               "joints": self._as_tensor(alt.joints).reshape(1, NUM_BODY_JOINTS, 3),
                               "joint_orientations": self._as_tensor(alt.joint_orientations).reshape(
                                   1, NUM_BODY_JOINTS, 3, 3),
                               "trans": self._as_tensor(alt.trans).reshape(1, 3),
                               "confidence": torch.tensor([min(max(float(alt.confidence), 0.0), 1.0)],
                                                          dtype=self.dtype, device=self.device)}
                    if not all(bool(torch.isfinite(v).all()) for v in alt_out.values()):
                        raise ValueError("non-finite fallback estimate")
            except Exception as exc:  # noqa: BLE001 - a failing hook must not stop the stream
                self._warn_once("fallback_error", f"fallback estimator failed ({type(exc).__name__}: {exc}); "
                                "using the model's estimate")
                alt = None
            if alt is not None:
                self.stats.fallback_frames += 1
                out = alt_out
                path = "fallback"
        source = "fallback" if path == "fallback" else "primary"
        if ctx.last is not None and ctx.last.get("source", "primary") != source:
            plan.transition = True  # hand-over between the model and the fallback
        out, path = self._cross_fade(ctx, out, plan, path)
        out["path"], out["source"] = path, source
        ctx.last = out
        return self._estimate(out, stamp, True, "ok", path, 0.0, mask[0].cpu())

    def _fill_for(self, frame: TrackerInput):
        """The fill-in readings of a fill-in fallback for ``frame`` (``fallback.fill_readings``), or None."""
        get = getattr(self.fallback, "fill_readings", None)
        if get is None:
            return None
        try:
            fill = get(frame)
            if fill is not None:
                p, r, m = (t.to(device=self.device, dtype=d) for t, d in zip(fill[:3], (self.dtype, self.dtype,
                                                                                       torch.bool)))
                w = torch.tensor(float(fill[3]), dtype=self.dtype, device=self.device)
                if p.shape != (12, 3) or r.shape != (12, 3, 3) or m.shape != (12,):
                    raise ValueError(f"fill readings of shapes {tuple(p.shape)}, {tuple(r.shape)}, {tuple(m.shape)}")
                if not (bool(torch.isfinite(p).all()) and bool(torch.isfinite(r).all())):
                    raise ValueError("non-finite fill readings")
                return p, r, m, w
        except Exception as exc:  # noqa: BLE001 - a failing hook must not stop the stream
            self._warn_once("fallback_error", f"fallback estimator failed ({type(exc).__name__}: {exc}); "
                            "using the model's estimate")
        return None

    def fill_readings(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor] | None:
        """The final sensors of the last frame this stream's model ran on, in the normalised frame
        (positions relative to the rendered back sensor, as the LGD renders them) and S_ORDER:
        positions ``(12, 3)`` m, rotations ``(12, 3, 3)`` and which of the 12 the model renders ``(12,)``;
        None before the first model frame of a segment. What a fill-in consumer substitutes for its
        missing sensors (:class:`~empose_core.streaming.two_stage.TwoStageFallback`)."""
        if self._ctx.rendered is None:
            return None
        rp, rr = self._ctx.rendered
        p12 = torch.zeros(12, 3, dtype=rp.dtype, device=rp.device).index_copy_(0, self.active, rp)
        r12 = torch.zeros(12, 3, 3, dtype=rr.dtype, device=rr.device).index_copy_(0, self.active, rr)
        m12 = torch.zeros(12, dtype=torch.bool, device=rp.device).index_fill_(0, self.active, True)
        return p12, r12, m12

    def _cross_fade(self, ctx: _Context, out: dict, plan: _Plan, path: str) -> tuple[dict, str]:
        n = self.transition_frames
        if plan.first or n <= 1:
            ctx.transition_left = 0
            return out, path
        if plan.transition:
            ctx.transition_left = n
        if ctx.transition_left > 0 and ctx.last is not None:
            w = 1.0 / ctx.transition_left
            ctx.transition_left -= 1
            if w < 1.0:
                return self._blend(ctx.last, out, w), "blend"
        return out, path

    def _segment_reset(self, ctx: _Context) -> None:
        ctx.normaliser.reset()
        ctx.rendered = None
        ctx.state = None
        ctx.shape = _Shape()
        ctx.last = None
        ctx.transition_left = 0

    _WORLD_KEYS = ("pose", "betas", "joints", "joint_orientations", "trans", "confidence")

    def _frame(self, p12, r12, m12, origin, heading, have, h, c, fixed, mean_beta, mean_beta0, deviation, rate,
               fill_in, fill_p, fill_r, fill_m, fill_w):
        """One model frame as a pure tensor function (compiled with ``compile=True``): the deploy
        normalisation with the held reference (:func:`_deploy_step`), :meth:`LeanModel.frame_core` and
        the world outputs (module docstring, steps 4-7, 9).

        Args:
            p12 ``(12, 3)``, r12 ``(12, 3, 3)``, m12 ``(12,)``: the frame in S_ORDER (world, zero-filled).
            origin, heading, have: the held reference (:class:`_HeldReference`).
            h, c, fixed, mean_beta, mean_beta0, deviation, rate: as :meth:`LeanModel.frame_core`.
            fill_in: whether the stream has a fill-in fallback (a constant of the compiled graph); then
            fill_p ``(12, 3)``, fill_r ``(12, 3, 3)``, fill_m ``(12,)`` bool, fill_w ``()``: substitute readings
            (normalised, S_ORDER) for the missing model sensors where ``fill_m``, fitted by the LGD steps at
            weight ``fill_w`` (:meth:`fill_readings` of a fill-in stream; ``fill_w`` = 0: none).
        Returns:
            beta, beta0, deviation', h, c, the new held origin, heading, have, the model sensors' mask
            ``(1, M)``, ``finite`` (``()`` bool: pose, betas, trans and joints are finite), ``filled`` (``()``
            bool: a sensor was filled in), the final render's normalised sensor positions ``(1, M, 3)`` and
            rotations ``(1, M, 3, 3)``, then the world outputs in ``_WORLD_KEYS`` order (rows of 1).
        """
        pn, rn, mn, o, hd, origin, heading, have = _deploy_step(p12, r12, m12, origin, heading, have)
        idx = self.active
        pos, rot, mask = pn.index_select(0, idx)[None], rn.index_select(0, idx)[None], mn.index_select(0, idx)[None]
        fit = None
        if fill_in:
            sub = ~mask & fill_m.index_select(0, idx)[None] & (fill_w > 0)
            fit = (torch.where(sub[..., None], fill_p.index_select(0, idx)[None], pos),
                   torch.where(sub[..., None, None], fill_r.index_select(0, idx)[None], rot),
                   mask.to(pos.dtype) + fill_w * sub.to(pos.dtype))
        out = self.lean.frame_core(pos, rot, mask, h, c, fixed, mean_beta, mean_beta0, deviation, rate, fit)
        theta, beta, beta0, dev = out[:4]
        world = self._world(theta, beta, RenderResult(*out[4:12]), o[None], hd[None], mask, m12[_ROOT][None])
        finite = torch.stack([torch.isfinite(world[k]).all() for k in ("pose", "betas", "trans", "joints")]).all()
        filled = sub.any() if fill_in else torch.zeros_like(finite)
        return (beta, beta0, dev, out[12], out[13], origin, heading, have, mask, finite, filled, out[4], out[5]) + \
            tuple(world[k] for k in self._WORLD_KEYS)

    def _run_rows(self, arrays, ctx: _Context, plan: _Plan, fill=None):
        """One streaming model frame (module docstring, steps 4-7, 9): advances the stream's state, held
        reference and shape; ``fill``: the ``(positions, rotations, available, weight)`` of :meth:`_frame`
        (None: no fill-in). Returns the world outputs (rows of 1), the model sensors' mask ``(1, M)``,
        whether the outputs are finite and whether a sensor was filled in."""
        p12, r12, m12 = arrays
        shape = ctx.shape
        fixed = not plan.warm
        zero_mean, zero_mean0, zero_dev = self._zero_shape
        if fixed:
            shape.freeze()
        rate = self._zero_rate
        if fixed and self.shape_update == "ema":
            rate = torch.tensor(1.0 - math.exp(-max(plan.dt, 0.0) / self.shape_ema_tau_s), dtype=self.dtype,
                                device=self.device)
        h = c = None
        if self.lean.recurrent:
            h, c = ctx.state if ctx.state is not None else self._zero_state
        ref = ctx.normaliser
        frame = self._core if self._core is not None else self._frame
        out = frame(p12, r12, m12, ref.origin, ref.heading, ref.have, h, c,
                    fixed,
                    shape.mean_beta[None] if fixed else zero_mean, shape.mean_beta0[None] if fixed else zero_mean0,
                    shape.deviation[None] if fixed else zero_dev, rate, self._fill_in,
                    *(fill if fill is not None else self._no_fill))
        beta, beta0, dev, h, c, ref.origin, ref.heading, ref.have, mask, finite, filled, rend_p, rend_r = out[:13]
        if fixed:
            shape.deviation = dev[0]
        else:
            shape.add_warm(beta, beta0)
        ctx.state = None if h is None else (h, c)
        ctx.rendered = (rend_p[0], rend_r[0])
        finite, filled = torch.stack([finite, filled]).tolist()
        return dict(zip(self._WORLD_KEYS, out[13:])), mask, finite, filled

    def _run_split(self, x, pos, rot, mask, theta0, beta0, plans, shape):
        lm = self.lean
        if plans[0].warm:
            theta, beta, fin = lm.refine(x, pos, rot, mask, theta0, beta0)
            shape.add_warm(beta, beta0)
        else:
            fixed = self._fixed_shape(shape, beta0, [p.dt for p in plans])
            theta, beta, fin = lm.refine(x, pos, rot, mask, theta0, beta0, fixed_beta=fixed)
        return theta, beta, fin

    def _fixed_shape(self, shape: _Shape, beta0: torch.Tensor, dts: list[float]) -> torch.Tensor:
        """The shape of post-warm-up rows (module docstring, step 6); advances the EMA over the rows."""
        shape.freeze()
        b = beta0.shape[0]
        if self.shape_update == "freeze":
            return shape.mean_beta.expand(b, -1)
        out = torch.empty_like(beta0)
        d = shape.deviation
        target = beta0 - shape.mean_beta0
        for i, dt in enumerate(dts):
            a = 1.0 - math.exp(-max(dt, 0.0) / self.shape_ema_tau_s)
            d = d + a * (target[i] - d)
            out[i] = shape.mean_beta + d
        shape.deviation = d
        return out

    # -- offline --------------------------------------------------------------------------------------
    def run_offline(self, measurements, timestamps=None, fps: float | None = None, chunk: int = 1024,
                    progress: Callable[[int, int], None] | None = None) -> OfflineResult:
        """The streaming computation over a whole recording at once (batched, ``chunk`` rows per call).

        Runs on a fresh stream context (the streaming state of this object is not touched); the
        results equal :meth:`step` called on every frame of a freshly constructed estimator, to
        float rounding. The fallback hook is not used offline (a warning says so).

        Args:
            measurements: a :class:`~empose_core.sensors.measurements.SensorMeasurements` ``(T, S, ...)``
                (world frame, names = sensor names), or a sequence of :class:`TrackerInput` with
                the same names and shapes (their timestamps are used).
            timestamps: ``(T,)`` seconds; default ``arange(T) / fps``.
            fps: frame rate when ``timestamps`` is None.
            chunk: rows per batched call (memory vs speed).
            progress: called with (frames done, T) after each chunk.
        Raises:
            InputError: inconsistent shapes, neither timestamps nor fps, a bad chunk size.
        """
        if chunk < 1:
            raise InputError(f"chunk must be positive, got {chunk}")
        t_start = time.perf_counter()
        old = torch.get_num_threads()
        if self.threads is not None and old != self.threads:
            torch.set_num_threads(self.threads)
        try:
            with torch.inference_mode():
                res = self._run_offline(measurements, timestamps, fps, chunk, progress)
        finally:
            if self.threads is not None and old != self.threads:
                torch.set_num_threads(old)
        res.seconds = time.perf_counter() - t_start
        return res

    def _offline_inputs(self, measurements, timestamps, fps):
        if isinstance(measurements, SensorMeasurements):
            if measurements.positions.dim() != 3:
                raise InputError(f"run_offline: measurements must be one stream (T, S, ...), got positions "
                                 f"{tuple(measurements.positions.shape)}")
            pos, rot, mask, names = (measurements.positions, measurements.rotations, measurements.mask,
                                     measurements.names)
            stamps = None
        else:
            frames = list(measurements)
            if not frames:
                raise InputError("run_offline: no frames")
            names = frames[0].names
            try:
                pos = torch.stack([torch.as_tensor(f.positions) for f in frames])
                rot = torch.stack([torch.as_tensor(f.rotations) for f in frames])
                mask = torch.stack([torch.ones(pos.shape[1], dtype=torch.bool) if f.mask is None
                                    else torch.as_tensor(f.mask).bool() for f in frames])
            except RuntimeError as exc:
                raise InputError(f"run_offline: frames of different shapes ({exc}); use step() per frame") from None
            if any(tuple(f.names or ()) != tuple(names or ()) for f in frames):
                raise InputError("run_offline: frames with different sensor names; use step() per frame")
            stamps = [f.timestamp for f in frames]
        t = pos.shape[0]
        if timestamps is not None:
            stamps = timestamps
        if stamps is None:
            if fps is None or not fps > 0:
                raise InputError("run_offline: give timestamps (T,) or a positive fps")
            stamps = np.arange(t, dtype=np.float64) / float(fps)
        stamps = np.asarray(torch.as_tensor(stamps, dtype=torch.float64).cpu(), dtype=np.float64).reshape(-1)
        if stamps.shape[0] != t:
            raise InputError(f"run_offline: {stamps.shape[0]} timestamps for {t} frames")
        return self._as_tensor(pos), self._as_tensor(rot), torch.as_tensor(mask).to(self.device).bool(), names, stamps

    def _run_offline(self, measurements, timestamps, fps, chunk, progress) -> OfflineResult:
        if self.fallback is not None:
            self._warn_once("offline_fallback", "run_offline does not use the fallback estimator")
        pos, rot, mask, names, stamps = self._offline_inputs(measurements, timestamps, fps)
        t = pos.shape[0]
        stats = StreamStats()
        ok_shapes = pos.dim() == 3 and pos.shape[-1] == 3 and rot.shape[:2] == pos.shape[:2] and \
            rot.shape[2:] in ((3, 3), (4,)) and mask.shape == pos.shape[:2]
        if not ok_shapes:
            raise InputError(f"run_offline: positions {tuple(pos.shape)}, rotations {tuple(rot.shape)}, mask "
                             f"{tuple(mask.shape)} do not fit (T, S, 3), (T, S, 3, 3) or (T, S, 4), (T, S)")
        idx, map_reason = self._mapping(names, pos.shape[1])
        if map_reason is not None:
            reasons_in: list[str | None] = [map_reason] * t
            arrays = None
            dropped = torch.zeros(t, dtype=torch.long)
        else:
            mats, nonfinite, badrot = self._check_readings(pos, rot, mask)
            arrays, reasons_in, dropped = self._to12(pos, mats, mask, nonfinite, badrot, idx)
        stats.dropped_sensors = int(dropped.sum())
        if arrays is not None:
            any_valid, back_ok, act = self._flags(arrays)
            any_valid, back_ok, act_l = any_valid.tolist(), back_ok.tolist(), [tuple(r) for r in act.tolist()]
        else:
            any_valid, back_ok, act_l = [False] * t, [False] * t, [()] * t
        control = _Control(self.reset_gap_s, self.shape_warmup_s)
        plans = [control.plan(float(stamps[i]), reasons_in[i], any_valid[i], back_ok[i], act_l[i]) for i in range(t)]
        for p in plans:
            self._count(stats, p, warn=False)
        # model frames per segment
        model_idx = [i for i, p in enumerate(plans) if p.kind == "model"]
        outs: dict[int, dict] = {}
        if model_idx:
            p12, r12, m12 = arrays
            seg_of = [plans[i].segment for i in model_idx]
            start = 0
            done = 0
            while start < len(model_idx):
                stop = start
                while stop < len(model_idx) and seg_of[stop] == seg_of[start]:
                    stop += 1
                frames = torch.tensor(model_idx[start:stop], dtype=torch.long, device=self.device)
                self._offline_segment(frames, [plans[i] for i in model_idx[start:stop]], p12, r12, m12, chunk, outs)
                done += stop - start
                if progress is not None:
                    progress(done, len(model_idx))
                start = stop
        return self._assemble(plans, outs, stamps, stats)

    def _offline_segment(self, frames, plans, p12, r12, m12, chunk, outs) -> None:
        pn, rn, mn, frame = deploy_normalise(p12[frames], r12[frames], m12[frames], _ROOT, MIN_HORIZONTAL, check_finite=False)
        idx = self.active
        pos, rot, mask = pn.index_select(1, idx), rn.index_select(1, idx), mn.index_select(1, idx)
        back = m12[frames, _ROOT]
        n = frames.shape[0]
        state = None
        shape = _Shape()
        lm = self.lean
        # LSTM / init over the whole segment (chunked, state carried), then the LGD in chunks
        x = lm.features(pos, rot, mask)
        theta0, beta0 = [], []
        for s in range(0, n, chunk):
            th, be, state = lm.initial(x[s:s + chunk], state, sequence=True)
            theta0.append(th)
            beta0.append(be)
        theta0, beta0 = torch.cat(theta0), torch.cat(beta0)
        results = []
        for s in range(0, n, chunk):
            e = min(n, s + chunk)
            sub_plans = plans[s:e]
            warm = [p.warm for p in sub_plans]
            k = sum(warm)
            parts = []
            if k:
                parts.append(self._run_split(x[s:s + k], pos[s:s + k], rot[s:s + k], mask[s:s + k], theta0[s:s + k],
                                             beta0[s:s + k], sub_plans[:k], shape))
            if k < e - s:
                parts.append(self._run_split(x[s + k:e], pos[s + k:e], rot[s + k:e], mask[s + k:e], theta0[s + k:e],
                                             beta0[s + k:e], sub_plans[k:], shape))
            for theta, beta, fin in parts:
                results.append((theta, beta, fin))
        theta = torch.cat([r[0] for r in results])
        beta = torch.cat([r[1] for r in results])
        fin = RenderResult(*[torch.cat([getattr(r[2], f) for r in results]) for f in RenderResult.__dataclass_fields__
                             if f not in ("grad_theta", "grad_beta")])
        out = self._world(theta, beta, fin, frame.origin, frame.rotation, mask, back)
        finite = torch.ones(n, dtype=torch.bool, device=theta.device)
        for k in ("pose", "betas", "trans", "joints"):
            finite &= torch.isfinite(out[k]).flatten(1).all(-1)
        finite = finite.tolist()
        for j, i in enumerate(frames.tolist()):
            outs[i] = {k: v[j:j + 1] for k, v in out.items()}
            outs[i]["_finite"] = finite[j]

    def _assemble(self, plans: list[_Plan], outs: dict[int, dict], stamps, stats: StreamStats) -> OfflineResult:
        keys = ("pose", "betas", "joints", "joint_orientations", "trans", "confidence")
        rows: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
        valid, reasons, paths = [], [], []
        ctx = _Context(_Control(self.reset_gap_s, self.shape_warmup_s), _HeldReference(self.dtype, self.device))
        for i, p in enumerate(plans):
            if p.reset:
                self._segment_reset(ctx)
            if p.kind != "model":
                held = ctx.last if ctx.last is not None else self._rest
                if p.kind == "invalid":
                    ctx.transition_left = 0
                for k in keys:
                    rows[k].append(held[k] if k != "confidence" else torch.zeros_like(held[k]))
                valid.append(False)
                reasons.append(p.reason)
                paths.append("none")
                continue
            out = dict(outs[i])
            if not out.pop("_finite"):  # a diverged network: invalid (no reset offline, see docs)
                stats.valid -= 1
                stats.invalid["model_output"] = stats.invalid.get("model_output", 0) + 1
                held = ctx.last if ctx.last is not None else self._rest
                for k in keys:
                    rows[k].append(held[k] if k != "confidence" else torch.zeros_like(held[k]))
                valid.append(False)
                reasons.append("model_output: non-finite network output")
                paths.append("none")
                continue
            out, path = self._cross_fade(ctx, out, p, self.kind)
            out["path"] = path
            ctx.last = out
            for k in keys:
                rows[k].append(out[k])
            valid.append(True)
            reasons.append("ok")
            paths.append(path)
        cat = {k: (torch.cat(v).detach().to("cpu", torch.float32) if v else None) for k, v in rows.items()}
        return OfflineResult(torch.as_tensor(stamps, dtype=torch.float64), cat["pose"], cat["betas"], cat["joints"],
                             cat["joint_orientations"], cat["trans"], torch.tensor(valid, dtype=torch.bool),
                             cat["confidence"], reasons, paths, stats)
