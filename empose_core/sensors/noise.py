"""Noise models for EM tracker streams: jitter, dropouts, magnetic distortion, range limits.

Every model is a small frozen dataclass with documented parameters (metres, radians, seconds, Hz)
and ``__call__(meas, generator, fps) -> SensorMeasurements``:

* pure: the input is never modified; a new :class:`SensorMeasurements` is returned;
* batched: works on ``(T, S, ...)`` streams and on ``(..., T, S, ...)`` batches, drawing
  independent noise for every stream of a batch ("per sequence" below means per stream);
* seedable: every random number comes from the given ``torch.Generator`` (never the global RNG),
  so the same generator state gives the same output;
* mask-explicit: a missing reading is ``mask == False``; the values under a False mask entry are
  zero-filled in every output (also the ones that were not zero in the input).

Models are composed with :class:`Compose` (applied left to right, one generator). ``make_noise``
builds models from a name, a ``{'name': ..., param: value}`` dict, a list (composition) or a named
profile (``noise_profile_names()``). ``to_spec`` is its inverse (JSON/YAML-able).

Frames: positions and rotations are in the world / EM source frame of the data (SMPL y-up inside
the core: y up, the body faces +z, +x is the subject's left). Rotation matrices have the sensor
axes as columns: a right-multiplied perturbation ``R @ dR`` acts in the sensor's own frame, a
left-multiplied one ``dR @ R`` in the world frame.

Physical background (EM-POSE supplement sec. 9): dropped frames (sensor malfunction, wireless
loss), increased jitter outside the calibrated range, magnetic distortion. EM-POSE's source is
body-worn and its nominal working range is 0.3-1 m, so the distance-dependent models default to
the ``back`` sensor as the source position. See ``docs/noise-models.md``.
"""
from __future__ import annotations

import math
from dataclasses import MISSING, dataclass, field, fields, replace
from typing import Any, ClassVar, Sequence

import torch

from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix
from empose_core.sensors.measurements import SensorMeasurements

__all__ = [
    "NoiseModel", "Compose", "PositionJitter", "OrientationJitter", "RangeJitter", "DropFrames",
    "DropBursts", "DropSensorsHalfSequence", "DropSensorsForSeconds", "MagneticDistortion",
    "WirelessFrameDrops", "OutOfRange", "make_noise", "to_spec", "noise_model_names",
    "noise_profile_names", "noise_profile", "noise_model_parameters",
]

SourceSpec = str | tuple[float, float, float]


# ----------------------------------------------------------------------------------------------
# helpers


def _check_number(owner: str, name: str, value: Any, lo: float | None = 0.0, hi: float | None = None,
                  lo_open: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise InputError(f"{owner}: '{name}' must be a finite number, got {value!r}")
    if lo is not None and (value < lo or (lo_open and value == lo)):
        rel = ">" if lo_open else ">="
        raise InputError(f"{owner}: '{name}' must be {rel} {lo}, got {value!r}")
    if hi is not None and value > hi:
        raise InputError(f"{owner}: '{name}' must be <= {hi}, got {value!r}")
    return float(value)


def _check_int(owner: str, name: str, value: Any, lo: int = 0) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise InputError(f"{owner}: '{name}' must be an integer >= {lo}, got {value!r}")
    return value


def _check_range(owner: str, lo_name: str, lo: float, hi_name: str, hi: float) -> None:
    if lo > hi:
        raise InputError(f"{owner}: parameter '{lo_name}' ({lo}) must not exceed '{hi_name}' ({hi})")


def _normalise_source(owner: str, source: Any) -> SourceSpec:
    if isinstance(source, str):
        if not source:
            raise InputError(f"{owner}: parameter 'source' must be a sensor name, 'origin' or (x, y, z)")
        return source
    try:
        xyz = tuple(float(v) for v in source)
    except (TypeError, ValueError):
        xyz = ()
    if len(xyz) != 3 or not all(math.isfinite(v) for v in xyz):
        raise InputError(f"{owner}: parameter 'source' must be a sensor name, 'origin' or a finite "
                         f"(x, y, z) position in metres, got {source!r}")
    return xyz  # type: ignore[return-value]


def _normalise_names(owner: str, names: Any) -> tuple[str, ...] | None:
    if names is None:
        return None
    if isinstance(names, str) or not all(isinstance(n, str) for n in names):
        raise InputError(f"{owner}: parameter 'sensors' must be a list of sensor names or None, "
                         f"got {names!r}")
    out = tuple(names)
    if not out:
        raise InputError(f"{owner}: parameter 'sensors' must not be empty (use None for all sensors)")
    return out


def _rand(gen: torch.Generator, shape: Sequence[int], like: torch.Tensor) -> torch.Tensor:
    """U[0, 1) of ``shape`` drawn on the generator's device, returned with ``like``'s dtype/device."""
    return torch.rand(tuple(shape), generator=gen, device=gen.device, dtype=like.dtype).to(like.device)


def _randn(gen: torch.Generator, shape: Sequence[int], like: torch.Tensor) -> torch.Tensor:
    """N(0, 1) of ``shape`` drawn on the generator's device, returned with ``like``'s dtype/device."""
    return torch.randn(tuple(shape), generator=gen, device=gen.device, dtype=like.dtype).to(like.device)


def _random_unit_vectors(gen: torch.Generator, shape: Sequence[int], like: torch.Tensor) -> torch.Tensor:
    """Directions uniform on the unit sphere, ``shape + (3,)``."""
    v = _randn(gen, tuple(shape) + (3,), like)
    return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def _randint_below(gen: torch.Generator, n: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    """Integers uniform in ``[0, n)`` elementwise (``n`` >= 1, long tensor of any shape)."""
    u = _rand(gen, n.shape, like)
    return torch.minimum((u * n.to(like.dtype)).long(), n - 1)


def _seconds_to_frames(seconds: torch.Tensor, fps: float) -> torch.Tensor:
    """Durations (s) -> whole frames, at least 1."""
    return torch.round(seconds * fps).long().clamp_min(1)


def _burst_mask(starts: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
    """Frames covered by bursts. ``starts`` bool and ``lengths`` long, both ``(..., T, X)``.

    A burst starting at frame t with length L covers frames [t, t + L). Overlapping bursts merge.
    """
    T = starts.shape[-2]
    t = torch.arange(T, device=starts.device).reshape(T, 1)
    end = torch.where(starts, t + lengths, torch.full_like(lengths, -1))
    return torch.cummax(end, dim=-2).values > t


def _window_in_time(start: torch.Tensor, length: torch.Tensor, T: int) -> torch.Tensor:
    """``(...)`` start/length (frames) -> ``(..., T)`` bool, True on [start, start + length)."""
    t = torch.arange(T, device=start.device)
    return (t >= start[..., None]) & (t < (start + length)[..., None])


def _sensor_indices(owner: str, names: tuple[str, ...] | None, stream_names: tuple[str, ...],
                    device: torch.device) -> torch.Tensor:
    if names is None:
        return torch.arange(len(stream_names), device=device)
    unknown = [n for n in names if n not in stream_names]
    if unknown:
        raise InputError(f"{owner}: parameter 'sensors' names {unknown}, which are not in this stream "
                         f"(it has {list(stream_names)})")
    return torch.tensor([stream_names.index(n) for n in names], dtype=torch.long, device=device)


def _choose_sensors(gen: torch.Generator, lead: tuple[int, ...], num_sensors: int, candidates: torch.Tensor,
                    kmin: int, kmax: int, like: torch.Tensor) -> torch.Tensor:
    """Per stream, k ~ U{kmin..kmax} distinct sensors out of ``candidates``: ``lead + (S,)`` bool."""
    C = candidates.numel()
    k = kmin + _randint_below(gen, torch.full(lead, kmax - kmin + 1, dtype=torch.long, device=like.device),
                              like)
    k = k.clamp_max(C)
    scores = _rand(gen, lead + (C,), like)
    ranks = scores.argsort(dim=-1).argsort(dim=-1)
    chosen_c = ranks < k[..., None]
    chosen = torch.zeros(lead + (num_sensors,), dtype=torch.bool, device=like.device)
    chosen[..., candidates] = chosen_c
    return chosen


def _source_positions(owner: str, source: SourceSpec, meas: SensorMeasurements,
                      positions: torch.Tensor) -> torch.Tensor:
    """Source position per frame, ``(..., T, 1, 3)`` metres.

    A sensor name uses that sensor's position; in frames where it is invalid, the position of the
    most recent valid frame is used (the first valid one before that), and the origin if the
    sensor is never valid in the stream.
    """
    shape = positions.shape[:-2] + (1, 3)
    if isinstance(source, tuple):
        return torch.tensor(source, dtype=positions.dtype, device=positions.device).expand(shape)
    if source == "origin":
        return torch.zeros(shape, dtype=positions.dtype, device=positions.device)
    if source not in meas.names:
        raise InputError(f"{owner}: parameter 'source' is {source!r}, which is not a sensor of this "
                         f"stream (it has {list(meas.names)}); use a sensor name, 'origin' or (x, y, z)")
    s = meas.names.index(source)
    p = positions[..., s, :]  # (..., T, 3)
    valid = meas.mask[..., s]  # (..., T)
    T = valid.shape[-1]
    t = torch.arange(T, device=valid.device)
    last = torch.cummax(torch.where(valid, t, torch.full_like(t, -1)).expand(valid.shape), dim=-1).values
    first = torch.where(valid, t, torch.full_like(t, T)).amin(dim=-1, keepdim=True)
    idx = torch.where(last >= 0, last, first).clamp_max(T - 1)
    filled = torch.gather(p, -2, idx[..., None].expand(p.shape))
    any_valid = valid.any(dim=-1)[..., None, None]
    filled = torch.where(any_valid, filled, torch.zeros_like(filled))
    return filled[..., None, :]


def _finish(meas: SensorMeasurements, positions: torch.Tensor, rotations: torch.Tensor,
            mask: torch.Tensor) -> SensorMeasurements:
    """New measurements with everything under a False mask set to zero."""
    positions = torch.where(mask[..., None], positions, torch.zeros((), dtype=positions.dtype,
                                                                    device=positions.device))
    rotations = torch.where(mask[..., None, None], rotations,
                            torch.zeros((), dtype=rotations.dtype, device=rotations.device))
    return SensorMeasurements(positions, rotations, mask, meas.names)


# ----------------------------------------------------------------------------------------------
# base class


@dataclass(frozen=True)
class NoiseModel:
    """Base of all noise models: validates the call and zero-fills masked values in the output.

    Subclasses set the class attribute ``name`` (the registry key) and implement ``_apply``.
    """

    name: ClassVar[str] = ""

    def __call__(self, meas: SensorMeasurements, generator: torch.Generator,
                 fps: float) -> SensorMeasurements:
        """Apply the noise to ``meas``; returns new measurements, the input is left unchanged.

        Args:
            meas: positions ``(..., T, S, 3)`` m, rotations ``(..., T, S, 3, 3)``, mask ``(..., T, S)``.
            generator: the source of every random number (its device may differ from the data's).
            fps: frame rate of the stream in Hz (converts the models' seconds and Hz to frames).
        """
        owner = type(self).__name__
        if not isinstance(meas, SensorMeasurements):
            raise InputError(f"{owner}: argument 'meas' must be SensorMeasurements, "
                             f"got {type(meas).__name__}")
        if not isinstance(generator, torch.Generator):
            raise InputError(f"{owner}: argument 'generator' must be a torch.Generator, "
                             f"got {type(generator).__name__}")
        _check_number(owner, "fps", fps, lo=0.0, lo_open=True)
        if not meas.positions.is_floating_point() or not meas.rotations.is_floating_point():
            raise InputError(f"{owner}: sensor positions and rotations must be floating point, got "
                             f"{meas.positions.dtype} and {meas.rotations.dtype}")
        meas.check_finite(f"{owner} input")
        clean = _finish(meas, meas.positions, meas.rotations, meas.mask)
        out = self._apply(clean, generator, float(fps))
        return _finish(out, out.positions, out.rotations, out.mask)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        raise NotImplementedError(f"{type(self).__name__} must implement _apply (abstract base class)")


# ----------------------------------------------------------------------------------------------
# jitter


@dataclass(frozen=True)
class PositionJitter(NoiseModel):
    """White Gaussian position noise: ``p + sigma_m * N(0, I3)`` independently per frame and sensor.

    Parameters:
        sigma_m: standard deviation per axis, metres (default 0.005 = 5 mm).
    """

    name: ClassVar[str] = "position_jitter"
    sigma_m: float = 0.005

    def __post_init__(self) -> None:
        _check_number(type(self).__name__, "sigma_m", self.sigma_m)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        p = meas.positions + self.sigma_m * _randn(gen, meas.positions.shape, meas.positions)
        return replace(meas, positions=p)


@dataclass(frozen=True)
class OrientationJitter(NoiseModel):
    """White rotation noise in the sensor frame: ``R @ exp(angle * axis)``.

    Per frame and sensor the axis is uniform on the sphere and ``angle ~ N(0, sigma_rad^2)``, so the
    RMS rotation angle is ``sigma_rad`` (for small sigma). Right multiplication = the perturbation is
    expressed in the sensor's own frame. Results stay orthonormal with det 1.

    Parameters:
        sigma_rad: standard deviation of the rotation angle, radians (default 0.02 ~ 1.15 deg).
    """

    name: ClassVar[str] = "orientation_jitter"
    sigma_rad: float = 0.02

    def __post_init__(self) -> None:
        _check_number(type(self).__name__, "sigma_rad", self.sigma_rad)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        lead = meas.mask.shape
        axis = _random_unit_vectors(gen, lead, meas.rotations)
        angle = self.sigma_rad * _randn(gen, lead, meas.rotations)
        dR = axis_angle_to_matrix(axis * angle[..., None])
        return replace(meas, rotations=meas.rotations @ dR)


@dataclass(frozen=True)
class RangeJitter(NoiseModel):
    """Jitter that grows with the distance from the EM source (weaker field, lower SNR far away).

    With ``d = |p - source|`` and ``g = (d / ref_m) ** power`` per frame and sensor: positions get
    ``sigma_m * g * N(0, I3)`` and rotations a right-multiplied random rotation with angle
    ``~ N(0, (sigma_rad * g)^2)`` about a uniform axis (as :class:`OrientationJitter`).

    Parameters:
        sigma_m: position std per axis at ``ref_m``, metres (default 0.003).
        sigma_rad: rotation-angle std at ``ref_m``, radians (default 0.01).
        ref_m: reference distance, metres (default 1.0, EM-POSE's nominal range limit).
        power: growth exponent (default 2.0; a decision, not a measured value).
        source: sensor name whose position is the source, ``'origin'`` or (x, y, z) m (default 'back').
    """

    name: ClassVar[str] = "range_jitter"
    sigma_m: float = 0.003
    sigma_rad: float = 0.01
    ref_m: float = 1.0
    power: float = 2.0
    source: SourceSpec = "back"

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_number(o, "sigma_m", self.sigma_m)
        _check_number(o, "sigma_rad", self.sigma_rad)
        _check_number(o, "ref_m", self.ref_m, lo_open=True)
        _check_number(o, "power", self.power)
        object.__setattr__(self, "source", _normalise_source(o, self.source))

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        p, R = meas.positions, meas.rotations
        c = _source_positions(type(self).__name__, self.source, meas, p)
        g = ((p - c).norm(dim=-1) / self.ref_m) ** self.power  # (..., T, S)
        p = p + (self.sigma_m * g)[..., None] * _randn(gen, p.shape, p)
        axis = _random_unit_vectors(gen, g.shape, R)
        angle = self.sigma_rad * g * _randn(gen, g.shape, R)
        return replace(meas, positions=p, rotations=R @ axis_angle_to_matrix(axis * angle[..., None]))


# ----------------------------------------------------------------------------------------------
# dropouts


@dataclass(frozen=True)
class DropFrames(NoiseModel):
    """Single-frame dropouts: every (frame, sensor) reading is lost independently with probability ``p``.

    Parameters:
        p: dropout probability per frame and sensor, in [0, 1] (default 0.01).
    """

    name: ClassVar[str] = "drop_frames"
    p: float = 0.01

    def __post_init__(self) -> None:
        _check_number(type(self).__name__, "p", self.p, hi=1.0)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        drop = _rand(gen, meas.mask.shape, meas.positions) < self.p
        return replace(meas, mask=meas.mask & ~drop)


@dataclass(frozen=True)
class DropBursts(NoiseModel):
    """Bursts of consecutive lost frames for individual sensors (a sensor briefly malfunctions).

    Burst starts are a Bernoulli process per sensor: in every frame a burst starts with probability
    ``rate_hz / fps`` (a Poisson process of rate ``rate_hz`` per sensor per second, discretised).
    Each burst lasts ``d ~ U[min_s, max_s]`` seconds, i.e. ``max(1, round(d * fps))`` frames, and may
    run past the end of the stream. Overlapping bursts merge.

    Parameters:
        rate_hz: burst starts per sensor per second, Hz (default 0.05, one every 20 s); needs
            ``rate_hz <= fps``.
        min_s, max_s: burst duration range, seconds (default 0.1 .. 0.5).
        sensors: names of the sensors that may drop (default None = all).
    """

    name: ClassVar[str] = "drop_bursts"
    rate_hz: float = 0.05
    min_s: float = 0.1
    max_s: float = 0.5
    sensors: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_number(o, "rate_hz", self.rate_hz)
        _check_number(o, "min_s", self.min_s)
        _check_number(o, "max_s", self.max_s)
        _check_range(o, "min_s", self.min_s, "max_s", self.max_s)
        object.__setattr__(self, "sensors", _normalise_names(o, self.sensors))

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        o = type(self).__name__
        if self.rate_hz > fps:
            raise InputError(f"{o}: parameter 'rate_hz' ({self.rate_hz}) exceeds the frame rate fps={fps}")
        like = meas.positions
        shape = meas.mask.shape
        starts = _rand(gen, shape, like) < self.rate_hz / fps
        dur = self.min_s + (self.max_s - self.min_s) * _rand(gen, shape, like)
        cand = torch.zeros(shape[-1], dtype=torch.bool, device=like.device)
        cand[_sensor_indices(o, self.sensors, meas.names, like.device)] = True
        drop = _burst_mask(starts & cand, _seconds_to_frames(dur, fps))
        return replace(meas, mask=meas.mask & ~drop)


@dataclass(frozen=True)
class DropSensorsHalfSequence(NoiseModel):
    """One or several sensors missing for half a sequence (EM-POSE supplement sec. 9, joint mapper).

    Per stream (with probability ``probability``): ``k ~ U{min_sensors..max_sensors}`` distinct
    sensors are chosen from ``sensors``, and all of them are missing in one contiguous window of
    exactly ``floor(fraction * T)`` frames whose start is uniform over the valid starts.

    Parameters:
        min_sensors, max_sensors: how many sensors drop (default 1 .. 1; clipped to the candidates).
        fraction: share of the frames covered by the window, in [0, 1] (default 0.5).
        probability: chance that a stream gets the dropout at all, in [0, 1] (default 1.0).
        sensors: candidate sensor names (default None = all sensors of the stream).
    """

    name: ClassVar[str] = "drop_sensors_half_sequence"
    min_sensors: int = 1
    max_sensors: int = 1
    fraction: float = 0.5
    probability: float = 1.0
    sensors: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_int(o, "min_sensors", self.min_sensors, lo=0)
        _check_int(o, "max_sensors", self.max_sensors, lo=0)
        _check_range(o, "min_sensors", self.min_sensors, "max_sensors", self.max_sensors)
        _check_number(o, "fraction", self.fraction, hi=1.0)
        _check_number(o, "probability", self.probability, hi=1.0)
        object.__setattr__(self, "sensors", _normalise_names(o, self.sensors))

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        like = meas.positions
        lead, (T, S) = tuple(meas.mask.shape[:-2]), meas.mask.shape[-2:]
        cand = _sensor_indices(type(self).__name__, self.sensors, meas.names, like.device)
        chosen = _choose_sensors(gen, lead, S, cand, self.min_sensors, self.max_sensors, like)
        chosen &= (_rand(gen, lead, like) < self.probability)[..., None]
        L = int(math.floor(self.fraction * T))
        start = _randint_below(gen, torch.full(lead, T - L + 1, dtype=torch.long, device=like.device), like)
        in_window = _window_in_time(start, torch.full_like(start, L), T)
        drop = in_window[..., :, None] & chosen[..., None, :]
        return replace(meas, mask=meas.mask & ~drop)


@dataclass(frozen=True)
class DropSensorsForSeconds(NoiseModel):
    """A few sensors missing together for several seconds ("realistic dropouts").

    Per stream and event (with probability ``probability``): ``k ~ U{min_sensors..max_sensors}``
    distinct sensors are missing simultaneously for ``d ~ U[min_s, max_s]`` seconds
    (``max(1, round(d * fps))`` frames, at most T) in a window whose start is uniform over the
    starts that keep it inside the stream. ``num_events`` independent events per stream.

    Parameters:
        min_sensors, max_sensors: sensors per event (default 1 .. 2, as in EM-POSE's denoising
            evaluation: "1-2 missing sensors" out of 12).
        min_s, max_s: duration range, seconds (default 2.0 .. 5.0).
        num_events: events per stream (default 1).
        probability: chance of each event happening, in [0, 1] (default 1.0).
        sensors: candidate sensor names (default None = all).
    """

    name: ClassVar[str] = "drop_sensors_for_seconds"
    min_sensors: int = 1
    max_sensors: int = 2
    min_s: float = 2.0
    max_s: float = 5.0
    num_events: int = 1
    probability: float = 1.0
    sensors: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_int(o, "min_sensors", self.min_sensors, lo=0)
        _check_int(o, "max_sensors", self.max_sensors, lo=0)
        _check_range(o, "min_sensors", self.min_sensors, "max_sensors", self.max_sensors)
        _check_number(o, "min_s", self.min_s)
        _check_number(o, "max_s", self.max_s)
        _check_range(o, "min_s", self.min_s, "max_s", self.max_s)
        _check_int(o, "num_events", self.num_events, lo=0)
        _check_number(o, "probability", self.probability, hi=1.0)
        object.__setattr__(self, "sensors", _normalise_names(o, self.sensors))

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        like = meas.positions
        lead, (T, S) = tuple(meas.mask.shape[:-2]), meas.mask.shape[-2:]
        cand = _sensor_indices(type(self).__name__, self.sensors, meas.names, like.device)
        drop = torch.zeros(meas.mask.shape, dtype=torch.bool, device=like.device)
        for _ in range(self.num_events):
            chosen = _choose_sensors(gen, lead, S, cand, self.min_sensors, self.max_sensors, like)
            chosen &= (_rand(gen, lead, like) < self.probability)[..., None]
            dur = self.min_s + (self.max_s - self.min_s) * _rand(gen, lead, like)
            L = _seconds_to_frames(dur, fps).clamp_max(T)
            start = _randint_below(gen, T - L + 1, like)
            drop |= _window_in_time(start, L, T)[..., :, None] & chosen[..., None, :]
        return replace(meas, mask=meas.mask & ~drop)


@dataclass(frozen=True)
class WirelessFrameDrops(NoiseModel):
    """Whole frames lost (all sensors at once), e.g. lost wireless packets.

    In every frame a loss starts with probability ``p``; it lasts ``d ~ U[min_burst_s, max_burst_s]``
    seconds, i.e. ``max(1, round(d * fps))`` frames (the defaults give single frames, so ``p`` is
    then the share of lost frames up to overlaps).

    Parameters:
        p: probability per frame that a loss starts, in [0, 1] (default 0.005).
        min_burst_s, max_burst_s: loss duration range, seconds (default 0 .. 0 = one frame).
    """

    name: ClassVar[str] = "wireless_frame_drops"
    p: float = 0.005
    min_burst_s: float = 0.0
    max_burst_s: float = 0.0

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_number(o, "p", self.p, hi=1.0)
        _check_number(o, "min_burst_s", self.min_burst_s)
        _check_number(o, "max_burst_s", self.max_burst_s)
        _check_range(o, "min_burst_s", self.min_burst_s, "max_burst_s", self.max_burst_s)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        like = meas.positions
        shape = tuple(meas.mask.shape[:-1]) + (1,)  # (..., T, 1)
        starts = _rand(gen, shape, like) < self.p
        dur = self.min_burst_s + (self.max_burst_s - self.min_burst_s) * _rand(gen, shape, like)
        lost = _burst_mask(starts, _seconds_to_frames(dur, fps))
        return replace(meas, mask=meas.mask & ~lost)


# ----------------------------------------------------------------------------------------------
# distortion and range


@dataclass(frozen=True)
class MagneticDistortion(NoiseModel):
    """Smooth, time-correlated bias from field distortion (metal), growing with source distance.

    Model, per stream: a random vector field ``f(x, t)`` in R^6 (unit variance per component) that is
    a sample of a Gaussian process with squared-exponential kernel
    ``exp(-|dx|^2 / (2 length_scale_m^2)) * exp(-dt^2 / (2 time_scale_s^2))`` over world position x
    (the metal sits in the world) and time t, approximated by ``num_features`` random Fourier
    features. With ``g = |p - source| ** power`` (metres^power):

    * position: ``p + pos_gain * g * f[:3]``;
    * orientation: ``exp(rot_gain * g * f[3:]) @ R`` (left multiplication: the distortion bends the
      field, i.e. acts in the world/source frame).

    So at 1 m from the source the bias has a std of ``pos_gain`` metres per axis and ``rot_gain``
    radians per axis of the rotation vector; the source sensor itself is undistorted. The bias is
    smooth in time: for a static sensor its frame-to-frame change is ~``1 / (fps * time_scale_s)`` of
    its size. The gains are decisions (no measured EM-POSE distortion data): ~1 cm and 2 deg per axis
    at 1 m, "a few degrees" overall.

    Parameters:
        pos_gain: position bias std per axis at 1 m, metres per metre^power (default 0.01).
        rot_gain: rotation bias std per axis at 1 m, radians per metre^power (default 0.035 ~ 2 deg).
        power: distance exponent (default 2.0).
        length_scale_m: spatial correlation length, metres (default 0.5).
        time_scale_s: temporal correlation time, seconds (default 2.0).
        num_features: random Fourier features per stream (default 16).
        source: sensor name whose position is the source, ``'origin'`` or (x, y, z) m (default 'back').
    """

    name: ClassVar[str] = "magnetic_distortion"
    pos_gain: float = 0.01
    rot_gain: float = 0.035
    power: float = 2.0
    length_scale_m: float = 0.5
    time_scale_s: float = 2.0
    num_features: int = 16
    source: SourceSpec = "back"

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_number(o, "pos_gain", self.pos_gain)
        _check_number(o, "rot_gain", self.rot_gain)
        _check_number(o, "power", self.power)
        _check_number(o, "length_scale_m", self.length_scale_m, lo_open=True)
        _check_number(o, "time_scale_s", self.time_scale_s, lo_open=True)
        _check_int(o, "num_features", self.num_features, lo=1)
        object.__setattr__(self, "source", _normalise_source(o, self.source))

    def field(self, positions: torch.Tensor, times: torch.Tensor, gen: torch.Generator) -> torch.Tensor:
        """One random field sample per stream, evaluated at the sensors.

        Args:
            positions: ``(..., T, S, 3)`` world positions, metres.
            times: ``(T,)`` seconds.
        Returns:
            ``(..., T, S, 6)``, each component zero-mean with unit variance.
        """
        lead, F = tuple(positions.shape[:-3]), self.num_features
        omega = _randn(gen, lead + (F, 3), positions) / self.length_scale_m  # rad/m
        freq = _randn(gen, lead + (F,), positions) / self.time_scale_s  # rad/s
        phase = 2 * math.pi * _rand(gen, lead + (F,), positions)
        amp = _randn(gen, lead + (F, 6), positions)
        b = [slice(None)] * len(lead)
        arg = (torch.einsum("...tsk,...fk->...tsf", positions, omega)
               + times[:, None, None] * freq[(*b, None, None, slice(None))]
               + phase[(*b, None, None, slice(None))])
        return math.sqrt(2.0 / F) * torch.einsum("...tsf,...fc->...tsc", torch.cos(arg), amp)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        p, R = meas.positions, meas.rotations
        c = _source_positions(type(self).__name__, self.source, meas, p)
        g = (p - c).norm(dim=-1, keepdim=True) ** self.power  # (..., T, S, 1)
        times = torch.arange(meas.num_frames, device=p.device, dtype=p.dtype) / fps
        f = self.field(p, times, gen)
        p_new = p + self.pos_gain * g * f[..., :3]
        R_new = axis_angle_to_matrix(self.rot_gain * g * f[..., 3:]) @ R
        return replace(meas, positions=p_new, rotations=R_new)


_OUT_OF_RANGE_MODES = ("invalid", "garbage")


@dataclass(frozen=True)
class OutOfRange(NoiseModel):
    """Readings of sensors farther than ``max_range_m`` from the source.

    Modes:
        ``'invalid'`` (default): those readings are marked missing (mask False, zero-filled), as a
            driver that knows its range would report them.
        ``'garbage'``: the readings stay *valid* in the mask but get absurd, finite values, as a
            driver that does not check would deliver them: position = source + a uniform random
            direction * ``garbage_distance_m``, rotation = a matrix with N(0, 1) entries (not
            orthonormal). Use it to exercise downstream validity checks (range, orthonormality).

    Parameters:
        max_range_m: range limit, metres (default 1.0, EM-POSE's nominal working range 0.3-1 m).
        mode: ``'invalid'`` or ``'garbage'``.
        garbage_distance_m: distance of garbage positions from the source, metres (default 100).
        source: sensor name whose position is the source, ``'origin'`` or (x, y, z) m (default 'back').
    """

    name: ClassVar[str] = "out_of_range"
    max_range_m: float = 1.0
    mode: str = "invalid"
    garbage_distance_m: float = 100.0
    source: SourceSpec = "back"

    def __post_init__(self) -> None:
        o = type(self).__name__
        _check_number(o, "max_range_m", self.max_range_m)
        _check_number(o, "garbage_distance_m", self.garbage_distance_m)
        if self.mode not in _OUT_OF_RANGE_MODES:
            raise InputError(f"{o}: parameter 'mode' is {self.mode!r}, expected one of "
                             f"{list(_OUT_OF_RANGE_MODES)}")
        object.__setattr__(self, "source", _normalise_source(o, self.source))

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        p, R = meas.positions, meas.rotations
        c = _source_positions(type(self).__name__, self.source, meas, p)
        far = ((p - c).norm(dim=-1) > self.max_range_m) & meas.mask
        if self.mode == "invalid":
            return replace(meas, mask=meas.mask & ~far)
        junk_p = c + self.garbage_distance_m * _random_unit_vectors(gen, far.shape, p)
        junk_R = _randn(gen, R.shape, R)
        return replace(meas, positions=torch.where(far[..., None], junk_p, p),
                       rotations=torch.where(far[..., None, None], junk_R, R))


# ----------------------------------------------------------------------------------------------
# composition, registry, profiles


@dataclass(frozen=True)
class Compose(NoiseModel):
    """Apply ``models`` in order (left to right) with the same generator; empty = identity.

    Parameters:
        models: the noise models.
        label: a display name (e.g. the profile name); not part of equality.
    """

    name: ClassVar[str] = "compose"
    models: tuple[NoiseModel, ...] = ()
    label: str = field(default="", compare=False)

    def __post_init__(self) -> None:
        models = tuple(self.models)
        bad = [m for m in models if not isinstance(m, NoiseModel)]
        if bad:
            raise InputError(f"Compose: parameter 'models' must hold noise models, got {bad!r}")
        object.__setattr__(self, "models", models)

    def _apply(self, meas: SensorMeasurements, gen: torch.Generator, fps: float) -> SensorMeasurements:
        for m in self.models:
            meas = m(meas, gen, fps)
        return meas


_MODELS: dict[str, type[NoiseModel]] = {
    cls.name: cls for cls in (
        PositionJitter, OrientationJitter, RangeJitter, DropFrames, DropBursts,
        DropSensorsHalfSequence, DropSensorsForSeconds, MagneticDistortion, WirelessFrameDrops,
        OutOfRange)
}


def _profile_default() -> list[NoiseModel]:
    return [MagneticDistortion(), PositionJitter(sigma_m=0.003), OrientationJitter(sigma_rad=0.0175),
            DropFrames(p=0.002), DropBursts(rate_hz=0.02, min_s=0.1, max_s=0.5),
            WirelessFrameDrops(p=0.002, min_burst_s=0.0, max_burst_s=0.05)]


def _profile_realistic_dropouts() -> list[NoiseModel]:
    return _profile_default() + [DropSensorsForSeconds(min_sensors=1, max_sensors=2, min_s=2.0, max_s=5.0)]


def _profile_harsh() -> list[NoiseModel]:
    return [MagneticDistortion(pos_gain=0.03, rot_gain=0.1),
            OutOfRange(max_range_m=1.2),
            RangeJitter(sigma_m=0.005, sigma_rad=0.02),
            PositionJitter(sigma_m=0.01), OrientationJitter(sigma_rad=0.05),
            DropFrames(p=0.02), DropBursts(rate_hz=0.1, min_s=0.2, max_s=1.0),
            WirelessFrameDrops(p=0.01, min_burst_s=0.0, max_burst_s=0.1),
            DropSensorsForSeconds(min_sensors=1, max_sensors=3, min_s=1.0, max_s=5.0)]


def _profile_joint_mapper() -> list[NoiseModel]:
    # supplement sec. 9: "we randomly remove one or several sensor measurements from the input for half
    # the duration of the given sequence"; on top of the realistic profile, 3 of 4 windows get it
    return _profile_realistic_dropouts() + [DropSensorsHalfSequence(min_sensors=1, max_sensors=2, fraction=0.5,
                                                                    probability=0.75)]


_PROFILES: dict[str, Any] = {
    "none": lambda: [],
    # EM-POSE's released LGD RNN trains without measurement noise; its only augmentation is the
    # per-sequence offset draw (reference spec sec. 3.4/6), which the offsets module does.
    "paper": lambda: [],
    "default": _profile_default,
    "realistic_dropouts": _profile_realistic_dropouts,
    "harsh": _profile_harsh,
    "joint_mapper": _profile_joint_mapper,
}


def noise_model_names() -> tuple[str, ...]:
    """Registry names of the single noise models (``'position_jitter'``, ...)."""
    return tuple(_MODELS)


def noise_profile_names() -> tuple[str, ...]:
    """Names of the predefined profiles: none, paper, default, realistic_dropouts, harsh, joint_mapper."""
    return tuple(_PROFILES)


def noise_profile(name: str) -> Compose:
    """The named profile as a :class:`Compose` (labelled with the name); unknown -> InputError."""
    if name not in _PROFILES:
        raise InputError(f"unknown noise profile {name!r}; valid profiles: {list(_PROFILES)}")
    return Compose(tuple(_PROFILES[name]()), label=name)


def _valid_names() -> str:
    return f"noise models {list(_MODELS)} or profiles {list(_PROFILES)}"


def make_noise(spec: Any) -> NoiseModel:
    """Build a noise model from a spec.

    Accepted specs:
        * a :class:`NoiseModel` (returned as is) or None (the identity, ``Compose(())``);
        * a model name (``'position_jitter'``: default parameters) or a profile name (``'default'``);
        * a dict ``{'name': model_name, param: value, ...}`` (a profile name takes no parameters;
          ``{'name': 'compose', 'models': [...]}`` is a composition);
        * a list/tuple of specs: their composition, in order.

    Unknown names or parameters raise InputError naming them and listing the valid ones.
    """
    if spec is None:
        return Compose(())
    if isinstance(spec, NoiseModel):
        return spec
    if isinstance(spec, str):
        if spec in _MODELS:
            return _MODELS[spec]()
        if spec in _PROFILES:
            return noise_profile(spec)
        raise InputError(f"unknown noise {spec!r}; valid: {_valid_names()}")
    if isinstance(spec, (list, tuple)):
        return Compose(tuple(make_noise(s) for s in spec))
    if isinstance(spec, dict):
        if "name" not in spec:
            raise InputError(f"noise spec {spec!r} has no 'name' key; valid names: {_valid_names()}")
        name = spec["name"]
        params = {k: v for k, v in spec.items() if k != "name"}
        if name == "compose":
            extra = sorted(set(params) - {"models", "label"})
            if extra:
                raise InputError(f"noise 'compose': unknown parameter(s) {extra}; valid: ['models', 'label']")
            return Compose(tuple(make_noise(s) for s in params.get("models", ())),
                           label=str(params.get("label", "")))
        if name in _PROFILES and name not in _MODELS:
            if params:
                raise InputError(f"noise profile {name!r} takes no parameters, got {sorted(params)}")
            return noise_profile(name)
        if name not in _MODELS:
            raise InputError(f"unknown noise {name!r}; valid: {_valid_names()}")
        cls = _MODELS[name]
        valid = [f.name for f in fields(cls)]
        unknown = sorted(set(params) - set(valid))
        if unknown:
            raise InputError(f"noise {name!r}: unknown parameter(s) {unknown}; valid parameters: {valid}")
        return cls(**params)
    raise InputError(f"noise spec must be a name, a dict or a list, got {type(spec).__name__}")


def to_spec(model: NoiseModel) -> dict[str, Any] | list[Any]:
    """The JSON/YAML-able spec of ``model``; ``make_noise(to_spec(m)) == m``.

    A :class:`Compose` becomes a list of its models' specs; a model becomes
    ``{'name': ..., every parameter: value}`` with tuples written as lists.
    """
    if isinstance(model, Compose):
        return [to_spec(m) for m in model.models]
    if not isinstance(model, NoiseModel) or type(model).name not in _MODELS:
        raise InputError(f"to_spec: argument 'model' must be a registered noise model, got {model!r}")
    out: dict[str, Any] = {"name": type(model).name}
    for f in fields(model):
        v = getattr(model, f.name)
        out[f.name] = list(v) if isinstance(v, tuple) else v
    return out


# default values are read off the dataclasses for the docs and the CLI
def noise_model_parameters(name: str) -> dict[str, Any]:
    """``{parameter: default}`` of the registered model ``name``; unknown -> InputError."""
    if name not in _MODELS:
        raise InputError(f"unknown noise model {name!r}; valid: {list(_MODELS)}")
    return {f.name: (None if f.default is MISSING else f.default) for f in fields(_MODELS[name])}
