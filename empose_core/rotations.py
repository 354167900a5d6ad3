"""Batched rotation conversions in torch.

Every function works on arbitrary leading dimensions ``(...)`` and keeps dtype and device.
Representations:

* axis-angle ``(..., 3)``: direction = axis, norm = angle in radians (as in SMPL poses);
* rotation matrix ``(..., 3, 3)``, acting on column vectors (``y = R @ x``);
* quaternion ``(..., 4)`` in **(x, y, z, w)** order (as ROS messages and roma), unit norm,
  Hamilton convention;
* 6D ``(..., 6)``: the first two **columns** of the matrix, concatenated (Zhou et al. 2019).

All conversions are numerically safe near angle 0 (Taylor expansions, finite gradients) and
near pi (matrix -> quaternion picks the best-conditioned branch). Angles returned by
``matrix_to_axis_angle`` / ``quaternion_to_axis_angle`` lie in [0, pi].

Hand-written rather than a dependency: the core may only depend on torch and numpy, and these
few formulas are the hot path of skinning and the LGD loop.
"""
from __future__ import annotations

import torch

_EPS_SMALL = 1e-6  # below this angle^2 (rad^2) the Taylor branches are used


def skew(v: torch.Tensor) -> torch.Tensor:
    """Cross-product matrix: ``skew(v) @ u == cross(v, u)``. ``(..., 3) -> (..., 3, 3)``."""
    x, y, z = v.unbind(-1)
    o = torch.zeros_like(x)
    return torch.stack([o, -z, y, z, o, -x, -y, x, o], dim=-1).reshape(v.shape[:-1] + (3, 3))


def axis_angle_to_matrix(aa: torch.Tensor) -> torch.Tensor:
    """Rodrigues' formula. ``(..., 3)`` axis-angle (rad) -> ``(..., 3, 3)``."""
    theta2 = (aa * aa).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < _EPS_SMALL
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    k = skew(aa)
    eye = torch.eye(3, dtype=aa.dtype, device=aa.device).expand(k.shape)
    return eye + a * k + b * (k @ k)


def axis_angle_to_quaternion(aa: torch.Tensor) -> torch.Tensor:
    """``(..., 3)`` axis-angle -> ``(..., 4)`` unit quaternion (x, y, z, w) with w >= 0 for angle <= pi."""
    theta2 = (aa * aa).sum(-1, keepdim=True)
    small = theta2 < _EPS_SMALL
    theta = torch.where(small, torch.ones_like(theta2), theta2).sqrt()
    s = torch.where(small, 0.5 - theta2 / 48.0, torch.sin(0.5 * theta) / theta)
    c = torch.where(small, 1.0 - theta2 / 8.0, torch.cos(0.5 * theta))
    return torch.cat([aa * s, c], dim=-1)


def quaternion_to_axis_angle(q: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` quaternion (x, y, z, w), any norm -> ``(..., 3)`` axis-angle, angle in [0, pi]."""
    q = q * torch.where(q[..., 3:] < 0, -1.0, 1.0).to(q.dtype)  # q and -q are the same rotation
    v, w = q[..., :3], q[..., 3:]
    s2 = (v * v).sum(-1, keepdim=True)
    n2 = s2 + w * w
    small = s2 < _EPS_SMALL * n2
    s = torch.where(small, torch.ones_like(s2), s2).sqrt()
    wsafe = torch.where(small, w, torch.ones_like(w))
    # angle / |v| = 2 atan2(|v|, w) / |v|; for |v| -> 0: 2/w - 2|v|^2/(3 w^3).
    factor = torch.where(small, 2.0 / wsafe - 2.0 * s2 / (3.0 * wsafe ** 3),
                         2.0 * torch.atan2(s, w) / s)
    return v * factor


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """``(..., 4)`` quaternion (x, y, z, w), normalised internally -> ``(..., 3, 3)``."""
    x, y, z, w = q.unbind(-1)
    n = 2.0 / (q * q).sum(-1)
    xx, yy, zz = x * x * n, y * y * n, z * z * n
    xy, xz, yz = x * y * n, x * z * n, y * z * n
    wx, wy, wz = w * x * n, w * y * n, w * z * n
    m = torch.stack([1 - yy - zz, xy - wz, xz + wy,
                     xy + wz, 1 - xx - zz, yz - wx,
                     xz - wy, yz + wx, 1 - xx - yy], dim=-1)
    return m.reshape(q.shape[:-1] + (3, 3))


def matrix_to_quaternion(m: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` rotation matrix -> ``(..., 4)`` unit quaternion (x, y, z, w) with w >= 0.

    Computes the four Shepperd candidates and keeps, per matrix, the one whose pivot
    (4 q_i^2) is largest, so the result is well conditioned at every angle including pi.
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    # 4 q_i^2 for i = x, y, z, w
    piv = torch.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22,
                       1 - m00 - m11 + m22, 1 + m00 + m11 + m22], dim=-1)
    r = piv.clamp_min(1e-12).sqrt()  # 2 |q_i|
    rx, ry, rz, rw = r.unbind(-1)
    cand = torch.stack([
        torch.stack([rx * rx, m01 + m10, m02 + m20, m21 - m12], -1) / (2 * rx[..., None]),
        torch.stack([m01 + m10, ry * ry, m12 + m21, m02 - m20], -1) / (2 * ry[..., None]),
        torch.stack([m02 + m20, m12 + m21, rz * rz, m10 - m01], -1) / (2 * rz[..., None]),
        torch.stack([m21 - m12, m02 - m20, m10 - m01, rw * rw], -1) / (2 * rw[..., None]),
    ], dim=-2)  # (..., 4 candidates, 4)
    best = piv.argmax(-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(best.shape + (1, 4))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return q * torch.where(q[..., 3:] < 0, -1.0, 1.0).to(q.dtype)


def matrix_to_axis_angle(m: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 3)`` axis-angle with angle in [0, pi]."""
    return quaternion_to_axis_angle(matrix_to_quaternion(m))


def quaternion_multiply(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``q1 * q2`` of (x, y, z, w) quaternions; as matrices: R(q1) @ R(q2)."""
    x1, y1, z1, w1 = q1.unbind(-1)
    x2, y2, z2, w2 = q2.unbind(-1)
    return torch.stack([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2], dim=-1)


def quaternion_conjugate(q: torch.Tensor) -> torch.Tensor:
    """Conjugate (the inverse for unit quaternions) of (x, y, z, w) quaternions."""
    return torch.cat([-q[..., :3], q[..., 3:]], dim=-1)


def quaternion_normalize(q: torch.Tensor) -> torch.Tensor:
    """Unit (x, y, z, w) quaternions; a zero quaternion becomes the identity."""
    n = q.norm(dim=-1, keepdim=True)
    ident = torch.zeros_like(q)
    ident[..., 3] = 1.0
    return torch.where(n > 1e-12, q / n.clamp_min(1e-12), ident)


def quaternion_slerp(q0: torch.Tensor, q1: torch.Tensor, t: torch.Tensor | float) -> torch.Tensor:
    """Spherical linear interpolation along the shorter arc; (x, y, z, w) quaternions.

    ``q0``, ``q1``: ``(..., 4)`` unit quaternions; ``t``: broadcastable to ``(...)`` (0 -> q0, 1 -> q1).
    """
    t = torch.as_tensor(t, dtype=q0.dtype, device=q0.device)
    if t.dim() < q0.dim():
        t = t[..., None]
    dot = (q0 * q1).sum(-1, keepdim=True)
    q1 = torch.where(dot < 0, -q1, q1)
    dot = dot.abs().clamp(max=1.0)
    close = dot > 1.0 - 1e-6
    omega = torch.acos(torch.where(close, torch.zeros_like(dot), dot))
    so = torch.sin(omega)
    so = torch.where(close, torch.ones_like(so), so)
    w0 = torch.where(close, 1.0 - t, torch.sin((1.0 - t) * omega) / so)
    w1 = torch.where(close, t, torch.sin(t * omega) / so)
    return quaternion_normalize(w0 * q0 + w1 * q1)


def quaternion_sign_continuity(q: torch.Tensor, dim: int = -2) -> torch.Tensor:
    """Flip signs so consecutive quaternions along ``dim`` have a non-negative dot product.

    ``q``: ``(..., 4)`` with a time axis ``dim`` (counted before the last axis is fine, e.g. -2
    for ``(T, 4)``, -3 for ``(T, J, 4)``). The first element keeps its sign.
    """
    dim = dim % q.dim()
    if dim == q.dim() - 1:
        raise ValueError("dim must be a time axis, not the quaternion axis")
    n = q.shape[dim]
    if n < 2:
        return q.clone()
    a = q.narrow(dim, 1, n - 1)
    b = q.narrow(dim, 0, n - 1)
    flips = torch.where((a * b).sum(-1) < 0, -1.0, 1.0).to(q.dtype)
    ones = torch.ones_like(flips.narrow(dim, 0, 1))
    signs = torch.cumprod(torch.cat([ones, flips], dim=dim), dim=dim)
    return q * signs[..., None]


def matrix_to_rot6d(m: torch.Tensor) -> torch.Tensor:
    """``(..., 3, 3)`` -> ``(..., 6)``: first column then second column."""
    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def rot6d_to_matrix(d6: torch.Tensor) -> torch.Tensor:
    """``(..., 6)`` (two columns, not necessarily orthonormal) -> ``(..., 3, 3)`` by Gram-Schmidt."""
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / a1.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    a2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = a2 / a2.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    b3 = torch.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def geodesic_angle(r1: torch.Tensor, r2: torch.Tensor) -> torch.Tensor:
    """Angle (rad, in [0, pi]) of the rotation taking ``r1`` to ``r2``. ``(..., 3, 3)`` -> ``(...)``.

    Computed from the quaternion of ``r1^T r2`` (2 atan2(|v|, |w|)), which stays accurate near
    0 and pi where ``acos((trace - 1) / 2)`` loses precision.
    """
    q = matrix_to_quaternion(r1.transpose(-1, -2) @ r2)
    return 2.0 * torch.atan2(q[..., :3].norm(dim=-1), q[..., 3].abs())


def quaternion_angle(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Angle (rad, in [0, pi]) between two (x, y, z, w) unit quaternions, sign-invariant."""
    dot = (q1 * q2).sum(-1).abs().clamp(max=1.0)
    rel = quaternion_multiply(quaternion_conjugate(q1), q2)
    return 2.0 * torch.atan2(rel[..., :3].norm(dim=-1), dot)


_AXES = {"x": 0, "y": 1, "z": 2}


def rotation_about_axis(axis: str | torch.Tensor, angle: torch.Tensor | float) -> torch.Tensor:
    """Rotation by ``angle`` (rad, right-hand rule) about ``axis``.

    ``axis``: 'x', 'y', 'z' or a ``(..., 3)`` vector (normalised internally);
    ``angle``: scalar or ``(...)``. Returns ``(..., 3, 3)``.
    """
    if isinstance(axis, torch.Tensor):
        dtype = axis.dtype
    elif isinstance(angle, torch.Tensor) and angle.is_floating_point():
        dtype = angle.dtype
    else:
        dtype = torch.get_default_dtype()
    angle = torch.as_tensor(angle, dtype=dtype)
    if isinstance(axis, str):
        if axis.lower() not in _AXES:
            raise ValueError(f"unknown axis {axis!r}; use 'x', 'y' or 'z'")
        unit = torch.zeros(angle.shape + (3,), dtype=angle.dtype, device=angle.device)
        unit[..., _AXES[axis.lower()]] = 1.0
    else:
        unit = axis / axis.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        angle = angle.to(unit.device)
    return axis_angle_to_matrix(unit * angle[..., None])


def euler_to_matrix(angles: torch.Tensor, order: str = "XYZ") -> torch.Tensor:
    """Intrinsic Euler angles (rad) to matrices: order "XYZ" means R = Rx(a0) @ Ry(a1) @ Rz(a2).

    ``angles``: ``(..., 3)`` in the order of ``order`` (any permutation of X, Y, Z).
    """
    order = order.upper()
    if sorted(order) != ["X", "Y", "Z"]:
        raise ValueError(f"Euler order must be a permutation of 'XYZ', got {order!r}")
    out = None
    for i, ax in enumerate(order):
        r = rotation_about_axis(ax.lower(), angles[..., i])
        out = r if out is None else out @ r
    return out
