"""Keyframe interpolation and smooth noise for motion curves (numpy, float64, vectorised).

Times are seconds, values any unit (radians, metres); value arrays carry time on axis 0.
"""
from __future__ import annotations

import numpy as np


def min_jerk(tau: np.ndarray) -> np.ndarray:
    """Minimum-jerk (quintic) profile ``10 t^3 - 15 t^4 + 6 t^5`` of ``tau`` clipped to [0, 1].

    Zero velocity and acceleration at both ends; its peak speed is 1.875x the mean speed.
    """
    t = np.clip(tau, 0.0, 1.0)
    return t * t * t * (10.0 + t * (-15.0 + 6.0 * t))


def _segments(times: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    k = np.clip(np.searchsorted(times, t, side="right") - 1, 0, len(times) - 2)
    span = times[k + 1] - times[k]
    tau = np.where(span > 0, (t - times[k]) / np.where(span > 0, span, 1.0), 1.0)
    return k, np.clip(tau, 0.0, 1.0)


def interpolate_min_jerk(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Minimum-jerk interpolation through keyframes, stopping (zero velocity) at each key.

    ``times``: ``(K,)`` non-decreasing seconds; ``values``: ``(K, ...)``; ``t``: ``(T,)`` seconds.
    Returns ``(T, ...)``; before the first / after the last key the end values are held.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if len(times) == 1:
        return np.broadcast_to(values[0], (len(t),) + values.shape[1:]).copy()
    k, tau = _segments(times, np.asarray(t, dtype=np.float64))
    s = min_jerk(tau).reshape((-1,) + (1,) * (values.ndim - 1))
    return values[k] + (values[k + 1] - values[k]) * s


def interpolate_catmull_rom(times: np.ndarray, values: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Non-uniform Catmull-Rom (cubic Hermite) interpolation through keyframes, C1.

    Tangents are central differences ``(v[k+1] - v[k-1]) / (t[k+1] - t[k-1])`` and zero at the first
    and last key (the motion starts and ends at rest). Shapes as :func:`interpolate_min_jerk`.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    if len(times) == 1:
        return np.broadcast_to(values[0], (len(t),) + values.shape[1:]).copy()
    tang = np.zeros_like(values)
    if len(times) > 2:
        dt = (times[2:] - times[:-2]).reshape((-1,) + (1,) * (values.ndim - 1))
        tang[1:-1] = (values[2:] - values[:-2]) / np.where(dt > 0, dt, 1.0)
    k, tau = _segments(times, np.asarray(t, dtype=np.float64))
    h = (times[k + 1] - times[k]).reshape((-1,) + (1,) * (values.ndim - 1))
    u = tau.reshape((-1,) + (1,) * (values.ndim - 1))
    u2, u3 = u * u, u * u * u
    h00, h10, h01, h11 = 2 * u3 - 3 * u2 + 1, u3 - 2 * u2 + u, -2 * u3 + 3 * u2, u3 - u2
    return h00 * values[k] + h10 * h * tang[k] + h01 * values[k + 1] + h11 * h * tang[k + 1]


def gaussian_kernel(sigma_frames: float) -> np.ndarray:
    """Normalised (sum 1) Gaussian kernel with radius ``ceil(4 sigma)``."""
    r = max(1, int(np.ceil(4.0 * sigma_frames)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / max(sigma_frames, 1e-9)) ** 2)
    return g / g.sum()


def gaussian_smooth(x: np.ndarray, sigma_frames: float) -> np.ndarray:
    """Smooth ``x`` ``(T, ...)`` along time with a Gaussian (edge values extended). Returns a copy."""
    x = np.asarray(x, dtype=np.float64)
    if sigma_frames <= 0 or len(x) < 2:
        return x.copy()
    g = gaussian_kernel(sigma_frames)
    r = len(g) // 2
    flat = x.reshape(len(x), -1)
    pad = np.concatenate([np.repeat(flat[:1], r, 0), flat, np.repeat(flat[-1:], r, 0)], 0)
    n = len(pad) + len(g) - 1
    nfft = 1 << (n - 1).bit_length()
    out = np.fft.irfft(np.fft.rfft(pad, nfft, axis=0) * np.fft.rfft(g, nfft)[:, None], nfft, axis=0)
    return out[2 * r: 2 * r + len(x)].reshape(x.shape)


def smooth_noise(rng: np.random.Generator, num_frames: int, shape: tuple[int, ...], fps: float,
                 sigma_s: float) -> np.ndarray:
    """Band-limited Gaussian noise ``(num_frames, *shape)`` with unit standard deviation.

    White noise filtered with a Gaussian of ``sigma_s`` seconds (the correlation time); the filter
    is scaled so that the output variance is 1. Draws from ``rng`` only.
    """
    sig = max(sigma_s * fps, 1e-3)
    g = gaussian_kernel(sig)
    g = g / np.sqrt((g * g).sum())  # unit output variance for unit white noise
    r = len(g) // 2
    w = rng.standard_normal((num_frames + 2 * r,) + tuple(shape))
    flat = w.reshape(len(w), -1)
    n = len(flat) + len(g) - 1
    nfft = 1 << (n - 1).bit_length()
    out = np.fft.irfft(np.fft.rfft(flat, nfft, axis=0) * np.fft.rfft(g, nfft)[:, None], nfft, axis=0)
    return out[2 * r: 2 * r + num_frames].reshape((num_frames,) + tuple(shape))
