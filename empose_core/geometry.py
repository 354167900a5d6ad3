"""Batched rigid and similarity alignment, and rotation averaging, in torch.

Used by PA-MPJPE (Procrustes with scale), subject calibration (rotation averaging, supplement
Eq. 2-3) and the EM-accuracy analysis. Shapes: point sets ``(..., N, 3)``, rotations ``(..., 3, 3)``.
"""
from __future__ import annotations

import torch


def _det_fix(u: torch.Tensor, vh: torch.Tensor) -> torch.Tensor:
    """diag(1, 1, sign det(U V^T)) as ``(..., 3)`` (a zero determinant counts as +1)."""
    d = torch.linalg.det(u @ vh)
    ones = torch.ones_like(d)
    return torch.stack([ones, ones, torch.where(d < 0, -ones, ones)], dim=-1)


def nearest_rotation(m: torch.Tensor) -> torch.Tensor:
    """The rotation closest to ``m`` in the Frobenius norm (SVD projection onto SO(3)). ``(..., 3, 3)``."""
    u, _, vh = torch.linalg.svd(m)
    return (u * _det_fix(u, vh)[..., None, :]) @ vh


def rotation_average(rotations: torch.Tensor, weights: torch.Tensor | None = None) -> torch.Tensor:
    """Chordal L2 mean of rotations (supplement Eq. 2-3).

    With ``U S V^T = SVD(sum_i w_i R_i)`` the mean is ``U diag(1, 1, sign det(U V^T)) V^T``.

    Args:
        rotations: ``(..., N, 3, 3)``.
        weights: optional ``(..., N)`` non-negative weights (e.g. a validity mask).
    Returns:
        ``(..., 3, 3)``.
    """
    if weights is None:
        m = rotations.sum(-3)
    else:
        m = (rotations * weights[..., None, None].to(rotations.dtype)).sum(-3)
    return nearest_rotation(m)


def procrustes(x: torch.Tensor, y: torch.Tensor, scale: bool = True,
               weights: torch.Tensor | None = None):
    """Similarity (or rigid) transform minimising ``sum_i w_i ||s R x_i + t - y_i||^2``.

    Reflections are excluded (det R = +1), as in MATLAB's ``procrustes(..., 'reflection', false)``.

    Args:
        x: ``(..., N, 3)`` source points (e.g. predicted joints).
        y: ``(..., N, 3)`` target points (e.g. ground-truth joints).
        scale: fit the scale ``s`` (True) or keep ``s = 1`` (rigid).
        weights: optional ``(..., N)`` point weights.
    Returns:
        ``(s (...), R (..., 3, 3), t (..., 3))``.
    """
    if weights is None:
        w = torch.ones(x.shape[:-1], dtype=x.dtype, device=x.device)
    else:
        w = weights.to(x.dtype)
    wsum = w.sum(-1, keepdim=True).clamp_min(1e-12)
    mu_x = (x * w[..., None]).sum(-2) / wsum
    mu_y = (y * w[..., None]).sum(-2) / wsum
    x0 = x - mu_x[..., None, :]
    y0 = y - mu_y[..., None, :]
    cov = (y0 * w[..., None]).transpose(-1, -2) @ x0  # (..., 3, 3) = sum w y0 x0^T
    u, sv, vh = torch.linalg.svd(cov)
    d = _det_fix(u, vh)
    r = (u * d[..., None, :]) @ vh
    if scale:
        var_x = (w * (x0 * x0).sum(-1)).sum(-1).clamp_min(1e-12)
        s = (sv * d).sum(-1) / var_x
    else:
        s = torch.ones(x.shape[:-2], dtype=x.dtype, device=x.device)
    t = mu_y - s[..., None] * (r @ mu_x[..., None]).squeeze(-1)
    return s, r, t


def procrustes_align(x: torch.Tensor, y: torch.Tensor, scale: bool = True,
                     weights: torch.Tensor | None = None) -> torch.Tensor:
    """``x`` mapped by the optimal transform onto ``y`` (see :func:`procrustes`). ``(..., N, 3)``."""
    s, r, t = procrustes(x, y, scale=scale, weights=weights)
    return s[..., None, None] * (x @ r.transpose(-1, -2)) + t[..., None, :]


def apply_procrustes(x: torch.Tensor, s: torch.Tensor, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Apply a fitted transform to other points ``x`` ``(..., M, 3)``."""
    return s[..., None, None] * (x @ r.transpose(-1, -2)) + t[..., None, :]
