"""Resampling motion to a new frame rate: rotations by SQUAD/SLERP, translations by a cubic spline.

This is the AMASS -> 60 fps step of the reference preprocessing (reference-spec 1.3), written
from the facts, in torch (numpy for the spline's tridiagonal solve):

* Time grids: ``duration = F / fps_in``, ``t_in = arange(F) / fps_in``,
  ``t_out = arange(0, duration, 1 / fps_out)``, i.e. ``T = ceil(F * fps_out / fps_in)`` output frames
  (computed exactly, not with a floating-point ``arange`` that can gain a spurious last sample).
* Rotations: axis-angle -> quaternion (x, y, z, w) -> sign continuity along time -> SQUAD (default,
  as the reference) or SLERP between the two neighbouring input samples -> axis-angle with angle in
  [0, pi] (the reference can return norms in (pi, 2 pi]; ours are canonical, the same rotations).
  An output sample that falls exactly on an input frame is that frame's vector, bit-exact.
* Translation: a not-a-knot cubic spline (as ``scipy.interpolate.CubicSpline``'s default) or a
  natural one, implemented here because scipy is not a run-time dependency of ``empose_core``.
* Samples past the last input frame: when ``fps_out`` does not divide into the input grid, up to
  ``1/fps_in - 1/fps_out`` seconds of output lie after ``t_in[-1]``. We **clamp** them to the last
  input frame (hold the last pose); the reference extrapolates. Extrapolating a rotation spline is
  ill-conditioned, and holding the pose for less than one input frame is harmless.

Time is always the **first** axis here (AMASS arrays are ``(T, ...)``): ``(F, ...)`` in,
``(T, ...)`` out, any trailing dimensions (joints, xyz) are carried along.
"""
from __future__ import annotations

import math

import numpy as np
import torch

from empose_core.errors import InputError
from empose_core.rotations import (axis_angle_to_quaternion, quaternion_conjugate,
                                   quaternion_multiply, quaternion_normalize,
                                   quaternion_sign_continuity, quaternion_slerp,
                                   quaternion_to_axis_angle)

__all__ = [
    "num_output_frames", "time_grids", "source_positions", "interpolate_quaternions",
    "resample_quaternions", "resample_axis_angle", "cubic_spline", "resample_translation",
]

_METHODS = ("squad", "slerp")


def _check_rate(name: str, fps: float) -> float:
    try:
        f = float(fps)
    except (TypeError, ValueError):
        raise InputError(f"{name} must be a number (frames per second), got {fps!r}") from None
    if not math.isfinite(f) or f <= 0.0:
        raise InputError(f"{name} must be a positive finite frame rate, got {fps!r}")
    return f


def _check_frames(num_frames: int) -> int:
    if int(num_frames) != num_frames or num_frames < 1:
        raise InputError(f"number of frames must be a positive integer, got {num_frames!r}")
    return int(num_frames)


def num_output_frames(num_frames: int, fps_in: float, fps_out: float) -> int:
    """Number of samples of ``arange(0, num_frames / fps_in, 1 / fps_out)``: ``ceil(F fps_out / fps_in)``.

    Examples: 120 -> 60 fps gives ``ceil(F / 2)``; 60 -> 60 gives ``F``; 100 -> 60 gives ``ceil(0.6 F)``.
    A relative tolerance of 1e-9 absorbs floating-point noise in the ratio (so exactly representable
    durations never gain an extra sample).
    """
    f = _check_frames(num_frames)
    ratio = _check_rate("fps_out", fps_out) / _check_rate("fps_in", fps_in)
    x = f * ratio
    return max(1, int(math.ceil(x - 1e-9 * max(1.0, x))))


def time_grids(num_frames: int, fps_in: float, fps_out: float,
               dtype: torch.dtype = torch.float64) -> tuple[torch.Tensor, torch.Tensor]:
    """Input and output sample times in seconds: ``t_in`` ``(F,)`` and ``t_out`` ``(T,)``, both from 0."""
    f = _check_frames(num_frames)
    fi, fo = _check_rate("fps_in", fps_in), _check_rate("fps_out", fps_out)
    t = num_output_frames(f, fi, fo)
    return (torch.arange(f, dtype=torch.float64).div(fi).to(dtype),
            torch.arange(t, dtype=torch.float64).div(fo).to(dtype))


def source_positions(num_frames: int, fps_in: float, fps_out: float) -> torch.Tensor:
    """Output sample times expressed in input-frame units, ``t_out * fps_in``, clamped to ``[0, F-1]``.

    Returns ``(T,)`` float64. Computed as ``k * (fps_in / fps_out)`` so that an output time that
    coincides with an input frame (e.g. every output of 120 -> 60 fps) is exactly an integer.
    """
    f = _check_frames(num_frames)
    fi, fo = _check_rate("fps_in", fps_in), _check_rate("fps_out", fps_out)
    t = num_output_frames(f, fi, fo)
    pos = torch.arange(t, dtype=torch.float64) * (fi / fo)
    return pos.clamp(0.0, float(f - 1))


def _split_positions(pos: torch.Tensor, num_frames: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Left neighbour index ``(T,)`` long in ``[0, F-2]`` and fraction ``(T,)`` in ``[0, 1]``."""
    pos = pos.to(torch.float64).clamp(0.0, float(num_frames - 1))
    idx = pos.floor().long().clamp(0, max(num_frames - 2, 0))
    return idx, (pos - idx.to(torch.float64)).clamp(0.0, 1.0)


def _qlog(q: torch.Tensor) -> torch.Tensor:
    """Quaternion logarithm of unit (x, y, z, w) quaternions as the 3-vector ``axis * angle / 2``."""
    return 0.5 * quaternion_to_axis_angle(q)


def _qexp(v: torch.Tensor) -> torch.Tensor:
    """Inverse of :func:`_qlog`: ``(..., 3)`` -> unit (x, y, z, w) quaternion."""
    return axis_angle_to_quaternion(2.0 * v)


def _squad_controls(q: torch.Tensor) -> torch.Tensor:
    """SQUAD inner control points ``s_i = q_i exp(-(log(q_i^-1 q_{i+1}) + log(q_i^-1 q_{i-1})) / 4)``.

    ``q``: ``(F, ..., 4)`` sign-continuous unit quaternions (x, y, z, w). The end points use the
    neighbour that exists twice mirrored (i.e. ``s_0 = q_0``, ``s_{F-1} = q_{F-1}``).
    """
    if q.shape[0] < 3:
        return q.clone()
    qc = quaternion_conjugate(q[1:-1])
    lf = _qlog(quaternion_multiply(qc, q[2:]))
    lb = _qlog(quaternion_multiply(qc, q[:-2]))
    inner = quaternion_multiply(q[1:-1], _qexp(-0.25 * (lf + lb)))
    return torch.cat([q[:1], inner, q[-1:]], dim=0)


def interpolate_quaternions(q: torch.Tensor, pos: torch.Tensor, method: str = "squad") -> torch.Tensor:
    """Interpolate a quaternion time series at fractional frame positions.

    Args:
        q: ``(F, ..., 4)`` unit quaternions (x, y, z, w), time first. Signs are made continuous
            along time here (q and -q are the same rotation), so any sign convention is accepted.
        pos: ``(T,)`` positions in input-frame units (0 = first frame); values outside
            ``[0, F-1]`` are clamped (the end frames are held).
        method: ``"squad"`` (spherical cubic, C1 in angular velocity, as the reference) or
            ``"slerp"`` (piecewise geodesic, exact for constant angular velocity).

    Returns:
        ``(T, ..., 4)`` unit quaternions (x, y, z, w), same dtype as ``q``.
    """
    if method not in _METHODS:
        raise InputError(f"method must be one of {_METHODS}, got {method!r}")
    if q.dim() < 2 or q.shape[-1] != 4:
        raise InputError(f"quaternions must have shape (F, ..., 4), got {tuple(q.shape)}")
    if pos.dim() != 1:
        raise InputError(f"positions must have shape (T,), got {tuple(pos.shape)}")
    f = q.shape[0]
    qd = quaternion_sign_continuity(quaternion_normalize(q.to(torch.float64)), dim=0)
    if f == 1:
        return qd.expand((pos.shape[0],) + tuple(q.shape[1:])).clone().to(q.dtype)
    idx, h = _split_positions(pos.to(qd.device), f)
    h = h.reshape((-1,) + (1,) * (q.dim() - 2))  # (T, 1, ..., 1); slerp adds the last axis
    q0, q1 = qd[idx], qd[idx + 1]
    out = quaternion_slerp(q0, q1, h)
    if method == "squad":
        s = _squad_controls(qd)
        outer = quaternion_slerp(out, quaternion_slerp(s[idx], s[idx + 1], h), 2.0 * h * (1.0 - h))
        out = outer
    # Exactly on an input sample, return it unchanged (no round-off from the interpolation).
    out = torch.where((h == 0)[..., None], q0, torch.where((h == 1)[..., None], q1, out))
    return out.to(q.dtype)


def resample_quaternions(q: torch.Tensor, fps_in: float, fps_out: float,
                         method: str = "squad") -> torch.Tensor:
    """Resample ``(F, ..., 4)`` unit quaternions (x, y, z, w) from ``fps_in`` to ``fps_out``.

    Returns ``(T, ..., 4)``, signs continuous along time (the first frame's sign kept). Same rate:
    a normalised, sign-continuous copy.
    """
    if q.dim() < 2 or q.shape[-1] != 4:
        raise InputError(f"quaternions must have shape (F, ..., 4), got {tuple(q.shape)}")
    pos = source_positions(q.shape[0], fps_in, fps_out)
    return interpolate_quaternions(q, pos, method)


def resample_axis_angle(aa: torch.Tensor, fps_in: float, fps_out: float,
                        method: str = "squad") -> torch.Tensor:
    """Resample axis-angle rotations (radians) from ``fps_in`` to ``fps_out``.

    Args:
        aa: ``(F, ..., 3)`` axis-angle, time first (e.g. ``(F, 22, 3)`` SMPL root + body joints).
        fps_in, fps_out: frame rates (Hz).
        method: ``"squad"`` (default, as the reference) or ``"slerp"``.

    Returns:
        ``(T, ..., 3)`` with ``T = ceil(F fps_out / fps_in)``. Interpolated samples have angles in
        [0, pi]; samples that fall exactly on an input frame (all of them for 120 -> 60 fps) are
        that frame's vector, bit-exact (a norm > pi stays as it was). Equal rates return a copy.
        Computed in float64, returned in the input dtype. Output samples after the last input
        frame hold the last pose.
    """
    if aa.dim() < 2 or aa.shape[-1] != 3:
        raise InputError(f"axis-angle rotations must have shape (F, ..., 3), got {tuple(aa.shape)}")
    fi, fo = _check_rate("fps_in", fps_in), _check_rate("fps_out", fps_out)
    _check_frames(aa.shape[0])
    if fi == fo:
        return aa.clone()
    pos = source_positions(aa.shape[0], fi, fo)
    q = axis_angle_to_quaternion(aa.to(torch.float64))
    out = quaternion_to_axis_angle(interpolate_quaternions(q, pos, method))
    # Samples that coincide with an input frame keep the input vector exactly (norm > pi kept too).
    idx, h = _split_positions(pos, aa.shape[0])
    h = h.reshape((-1,) + (1,) * (aa.dim() - 1))
    src = aa.to(torch.float64)
    out = torch.where(h == 0, src[idx], torch.where(h == 1, src[(idx + 1).clamp(max=aa.shape[0] - 1)], out))
    return out.to(aa.dtype)


def _solve_tridiagonal(lower: np.ndarray, diag: np.ndarray, upper: np.ndarray,
                       rhs: np.ndarray) -> np.ndarray:
    """Thomas algorithm. ``lower[0]`` and ``upper[-1]`` are unused; ``rhs`` ``(m, K)`` -> ``(m, K)``."""
    m = diag.shape[0]
    cp = np.empty(m)
    rp = np.empty_like(rhs)
    cp[0] = upper[0] / diag[0]
    rp[0] = rhs[0] / diag[0]
    for i in range(1, m):
        denom = diag[i] - lower[i] * cp[i - 1]
        cp[i] = upper[i] / denom
        rp[i] = (rhs[i] - lower[i] * rp[i - 1]) / denom
    x = np.empty_like(rhs)
    x[-1] = rp[-1]
    for i in range(m - 2, -1, -1):
        x[i] = rp[i] - cp[i] * x[i + 1]
    return x


def _second_derivatives(x: np.ndarray, y: np.ndarray, bc: str) -> np.ndarray:
    """Knot second derivatives ``M`` ``(F, K)`` of the interpolating cubic spline of ``y`` ``(F, K)``."""
    n = x.shape[0] - 1  # number of intervals
    k = y.shape[1]
    if n < 2:
        return np.zeros((n + 1, k))  # 1 point: constant, 2 points: the straight line
    h = np.diff(x)
    d = np.diff(y, axis=0) / h[:, None]  # (n, K) interval slopes
    r = 6.0 * (d[1:] - d[:-1])  # (n-1, K), rows i = 1..n-1
    if bc == "natural":
        inner = _solve_tridiagonal(h[:-1].copy(), 2.0 * (h[:-1] + h[1:]), h[1:].copy(), r)
        zero = np.zeros((1, k))
        return np.concatenate([zero, inner, zero], axis=0)
    # not-a-knot: the third derivative is continuous at x_1 and x_{n-1}.
    if n == 2:  # both conditions coincide: the spline is the parabola through the 3 points
        m = 2.0 * (d[1] - d[0]) / (h[0] + h[1])
        return np.repeat(m[None, :], 3, axis=0)
    lower, diag, upper = h[:-1].copy(), 2.0 * (h[:-1] + h[1:]), h[1:].copy()
    # M_0 = ((h0 + h1) M_1 - h0 M_2) / h1, substituted into row 1
    diag[0] += h[0] * (h[0] + h[1]) / h[1]
    upper[0] -= h[0] * h[0] / h[1]
    # M_n = ((h_{n-2} + h_{n-1}) M_{n-1} - h_{n-1} M_{n-2}) / h_{n-2}, substituted into row n-1
    diag[-1] += h[-1] * (h[-2] + h[-1]) / h[-2]
    lower[-1] -= h[-1] * h[-1] / h[-2]
    inner = _solve_tridiagonal(lower, diag, upper, r)
    m0 = ((h[0] + h[1]) * inner[0] - h[0] * inner[1]) / h[1]
    mn = ((h[-2] + h[-1]) * inner[-1] - h[-1] * inner[-2]) / h[-2]
    return np.concatenate([m0[None], inner, mn[None]], axis=0)


def cubic_spline(x: torch.Tensor, y: torch.Tensor, x_new: torch.Tensor, bc: str = "not-a-knot",
                 extrapolate: bool = False) -> torch.Tensor:
    """Evaluate the C2 cubic spline through ``(x[i], y[i])`` at ``x_new``.

    Args:
        x: ``(F,)`` strictly increasing knots (e.g. seconds).
        y: ``(F, ...)`` values, time first; trailing dimensions are interpolated independently.
        x_new: ``(T,)`` query points.
        bc: ``"not-a-knot"`` (default; what ``scipy.interpolate.CubicSpline`` does by default,
            including its 3-point parabola case) or ``"natural"`` (zero second derivative at the ends).
        extrapolate: False (default) clamps queries to ``[x[0], x[-1]]`` (holds the end values);
            True continues the first/last cubic piece (scipy's behaviour).

    Returns:
        ``(T, ...)`` in the dtype of ``y`` (computed in float64 on the CPU, returned on y's device).
    """
    if bc not in ("not-a-knot", "natural"):
        raise InputError(f"bc must be 'not-a-knot' or 'natural', got {bc!r}")
    if x.dim() != 1 or y.dim() < 1 or y.shape[0] != x.shape[0] or x.shape[0] < 1:
        raise InputError(f"spline knots must be (F,) with values (F, ...), got x {tuple(x.shape)}, "
                         f"y {tuple(y.shape)}")
    if x_new.dim() != 1:
        raise InputError(f"spline query points must have shape (T,), got {tuple(x_new.shape)}")
    xn = x.detach().cpu().to(torch.float64).numpy()
    if xn.shape[0] > 1 and not np.all(np.diff(xn) > 0):
        raise InputError("spline knots x must be strictly increasing")
    yn = y.detach().cpu().to(torch.float64).numpy().reshape(y.shape[0], -1)
    qn = x_new.detach().cpu().to(torch.float64).numpy()
    if xn.shape[0] == 1:
        out = np.repeat(yn, qn.shape[0], axis=0)
    else:
        if not extrapolate:
            qn = np.clip(qn, xn[0], xn[-1])
        m = _second_derivatives(xn, yn, bc)
        i = np.clip(np.searchsorted(xn, qn, side="right") - 1, 0, xn.shape[0] - 2)
        h = (xn[i + 1] - xn[i])[:, None]
        a = (xn[i + 1] - qn)[:, None]  # distance to the right knot
        b = (qn - xn[i])[:, None]  # distance to the left knot
        out = ((m[i] * a ** 3 + m[i + 1] * b ** 3) / (6.0 * h)
               + (yn[i] / h - m[i] * h / 6.0) * a + (yn[i + 1] / h - m[i + 1] * h / 6.0) * b)
    res = torch.from_numpy(np.ascontiguousarray(out)).reshape((qn.shape[0],) + tuple(y.shape[1:]))
    return res.to(dtype=y.dtype, device=y.device)


def resample_translation(trans: torch.Tensor, fps_in: float, fps_out: float,
                         bc: str = "not-a-knot") -> torch.Tensor:
    """Resample a translation (or any smooth real signal) by a cubic spline over time.

    Args:
        trans: ``(F, ...)`` time first, e.g. ``(F, 3)`` metres.
        fps_in, fps_out: frame rates (Hz).
        bc: spline end condition, ``"not-a-knot"`` (default, as scipy's CubicSpline in the
            reference) or ``"natural"``.

    Returns:
        ``(T, ...)`` with ``T = ceil(F fps_out / fps_in)``; equal rates return an exact copy.
        Output samples after the last input frame hold the last value (clamped, no extrapolation).
    """
    if trans.dim() < 1:
        raise InputError(f"translation must have shape (F, ...), got {tuple(trans.shape)}")
    fi, fo = _check_rate("fps_in", fps_in), _check_rate("fps_out", fps_out)
    f = _check_frames(trans.shape[0])
    if fi == fo:
        return trans.clone()
    knots = torch.arange(f, dtype=torch.float64)  # input-frame units: the spline is scale invariant
    return cubic_spline(knots, trans, source_positions(f, fi, fo), bc=bc)
