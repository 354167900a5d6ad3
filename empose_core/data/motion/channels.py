"""Anatomical channels <-> SMPL local joint rotations (torch, batched).

A channel array is ``(..., 21, 3)`` radians, row ``j - 1`` for SMPL body joint ``j`` (1..21), columns
as in :data:`empose_core.data.motion.limits.JOINT_CHANNELS`. Rotations are local (relative to the
parent, in SMPL's world-aligned T-pose rest frames: y up, facing +z, +x = the subject's left).
Quaternions, where used, are (x, y, z, w).
"""
from __future__ import annotations

import torch

from empose_core.data.motion.limits import (CHANNEL_LOWER, CHANNEL_UPPER, JOINT_CHANNELS, LEFT_RIGHT_PAIRS,
                                            MAX_SWING)
from empose_core.errors import InputError
from empose_core.rotations import (axis_angle_to_matrix, euler_to_matrix, matrix_to_axis_angle,
                                   matrix_to_quaternion, quaternion_conjugate, quaternion_multiply,
                                   quaternion_to_axis_angle, rotation_about_axis)

_AX = {"x": 0, "y": 1, "z": 2}
_EULER = [s for s in JOINT_CHANNELS if s.kind == "euler"]
_SWING = [s for s in JOINT_CHANNELS if s.kind == "swing_twist"]


def _signs(dtype: torch.dtype, device: torch.device) -> torch.Tensor:
    return torch.tensor([s.signs for s in JOINT_CHANNELS], dtype=dtype, device=device)


def _rest_offset(spec, dtype, device) -> torch.Tensor:
    return rotation_about_axis("z", torch.tensor(spec.rest_offset_deg * torch.pi / 180.0, dtype=dtype,
                                                 device=device))


def matrix_to_euler(m: torch.Tensor, order: str) -> torch.Tensor:
    """Inverse of ``empose_core.rotations.euler_to_matrix`` for Tait-Bryan orders (three distinct axes).

    ``m``: ``(..., 3, 3)``; returns ``(..., 3)`` radians with the middle angle in [-pi/2, pi/2] and
    the others in (-pi, pi]. Intrinsic: ``m = R_a(e0) R_b(e1) R_c(e2)`` for ``order = 'abc'``.
    """
    i, j, k = (_AX[a] for a in order.lower())
    if len({i, j, k}) != 3:
        raise InputError(f"order {order!r}: need three distinct axes")
    eps = 1.0 if (j - i) % 3 == 1 else -1.0  # +1 for cyclic orders (XYZ, YZX, ZXY)
    e1 = torch.asin((eps * m[..., i, k]).clamp(-1.0, 1.0))
    e0 = torch.atan2(-eps * m[..., j, k], m[..., k, k])
    e2 = torch.atan2(-eps * m[..., i, j], m[..., i, i])
    return torch.stack([e0, e1, e2], dim=-1)


def compose_channels(ch: torch.Tensor) -> torch.Tensor:
    """Channels ``(..., 21, 3)`` (rad) -> local rotation matrices ``(..., 21, 3, 3)`` of joints 1..21."""
    if ch.shape[-2:] != (21, 3):
        raise InputError(f"channels: expected shape (..., 21, 3), got {tuple(ch.shape)}")
    signed = ch * _signs(ch.dtype, ch.device)
    out = torch.empty(ch.shape[:-1] + (3, 3), dtype=ch.dtype, device=ch.device)
    for s in _EULER:
        out[..., s.joint - 1, :, :] = euler_to_matrix(signed[..., s.joint - 1, :], s.order)
    for s in _SWING:
        v = signed[..., s.joint - 1, :]  # (flexion about x, abduction about z, twist about y), signed
        swing = torch.stack([v[..., 0], torch.zeros_like(v[..., 0]), v[..., 1]], dim=-1)
        twist = torch.stack([torch.zeros_like(v[..., 2]), v[..., 2], torch.zeros_like(v[..., 2])], dim=-1)
        r = axis_angle_to_matrix(swing) @ axis_angle_to_matrix(twist)
        if s.rest_offset_deg:
            r = r @ _rest_offset(s, ch.dtype, ch.device)
        out[..., s.joint - 1, :, :] = r
    return out


def decompose_channels(rot: torch.Tensor) -> torch.Tensor:
    """Local rotations ``(..., 21, 3, 3)`` of joints 1..21 -> channels ``(..., 21, 3)`` (rad).

    Exact inverse of :func:`compose_channels` within the Euler joints' middle-angle range (+-90 deg)
    and for swing angles below 180 deg.
    """
    if rot.shape[-3:] != (21, 3, 3):
        raise InputError(f"rotations: expected shape (..., 21, 3, 3), got {tuple(rot.shape)}")
    out = torch.empty(rot.shape[:-2] + (3,), dtype=rot.dtype, device=rot.device)
    for s in _EULER:
        out[..., s.joint - 1, :] = matrix_to_euler(rot[..., s.joint - 1, :, :], s.order)
    for s in _SWING:
        m = rot[..., s.joint - 1, :, :]
        if s.rest_offset_deg:
            m = m @ _rest_offset(s, rot.dtype, rot.device).transpose(-1, -2)
        q = matrix_to_quaternion(m)
        tw = torch.stack([torch.zeros_like(q[..., 1]), q[..., 1], torch.zeros_like(q[..., 1]), q[..., 3]], -1)
        tw = tw / tw.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        swing = quaternion_to_axis_angle(quaternion_multiply(q, quaternion_conjugate(tw)))
        twist = 2.0 * torch.atan2(tw[..., 1], tw[..., 3])
        twist = torch.remainder(twist + torch.pi, 2 * torch.pi) - torch.pi
        out[..., s.joint - 1, :] = torch.stack([swing[..., 0], swing[..., 2], twist], dim=-1)
    return out * _signs(rot.dtype, rot.device)


def clamp_channels(ch: torch.Tensor) -> torch.Tensor:
    """Clamp channels ``(..., 21, 3)`` to the limits (and the swing cones of hips and shoulders)."""
    lo = torch.tensor(CHANNEL_LOWER, dtype=ch.dtype, device=ch.device)
    hi = torch.tensor(CHANNEL_UPPER, dtype=ch.dtype, device=ch.device)
    out = torch.minimum(torch.maximum(ch, lo), hi)
    for s in _SWING:
        r = s.joint - 1
        mag = out[..., r, :2].norm(dim=-1, keepdim=True)
        cap = torch.as_tensor(float(MAX_SWING[r]), dtype=ch.dtype, device=ch.device)
        scale = torch.where(mag > cap, cap / mag.clamp_min(1e-12), torch.ones_like(mag))
        out[..., r, :2] = out[..., r, :2] * scale
    return out


def channels_within_limits(ch: torch.Tensor, tol: float = 1e-3) -> torch.Tensor:
    """``(..., 21, 3)`` channels -> ``(..., 21)`` bool: every channel within its limits (+- ``tol`` rad)."""
    lo = torch.tensor(CHANNEL_LOWER, dtype=ch.dtype, device=ch.device)
    hi = torch.tensor(CHANNEL_UPPER, dtype=ch.dtype, device=ch.device)
    ok = ((ch >= lo - tol) & (ch <= hi + tol)).all(dim=-1)
    swing = torch.tensor(MAX_SWING, dtype=ch.dtype, device=ch.device)
    mag = ch[..., :2].norm(dim=-1)
    is_swing = torch.isfinite(swing)
    return ok & (~is_swing | (mag <= torch.where(is_swing, swing, torch.zeros_like(swing)) + tol))


def _body_rotations(poses: torch.Tensor) -> torch.Tensor:
    if poses.shape[-1] == 3 and poses.dim() >= 2 and poses.shape[-2] in (21, 22):
        aa = poses[..., -21:, :]
    elif poses.shape[-1] in (63, 66):
        aa = poses[..., -63:].reshape(poses.shape[:-1] + (21, 3))
    else:
        raise InputError(f"poses: expected (..., 22, 3), (..., 21, 3), (..., 66) or (..., 63) axis-angle, "
                         f"got shape {tuple(poses.shape)}")
    return axis_angle_to_matrix(aa)


def pose_to_channels(poses: torch.Tensor) -> torch.Tensor:
    """Axis-angle body poses -> channels ``(..., 21, 3)`` (rad).

    ``poses``: ``(..., 22, 3)`` (root first, ignored), ``(..., 21, 3)``, ``(..., 66)`` or ``(..., 63)``.
    """
    return decompose_channels(_body_rotations(poses))


def channels_to_pose(ch: torch.Tensor) -> torch.Tensor:
    """Channels ``(..., 21, 3)`` -> axis-angle ``(..., 21, 3)`` local rotations of joints 1..21."""
    return matrix_to_axis_angle(compose_channels(ch))


def joint_angles_within_limits(poses: torch.Tensor, tol_deg: float = 0.5) -> torch.Tensor:
    """Per-joint limit check of axis-angle poses: ``(..., 21)`` bool, True where inside the limits.

    ``poses``: ``(..., 22, 3)`` (root first, ignored), ``(..., 21, 3)``, ``(..., 66)`` or ``(..., 63)``
    radians, SMPL order. A joint passes when all three channels (see ``limits.JOINT_CHANNELS``) are
    within their limits to ``tol_deg`` degrees and, for hips/shoulders, the swing is within its cone.
    """
    poses = torch.as_tensor(poses)
    if not poses.is_floating_point():
        poses = poses.double()
    if torch.isnan(poses).any():
        raise InputError("poses: contains NaN")
    ch = pose_to_channels(poses.double())
    return channels_within_limits(ch, tol=tol_deg * torch.pi / 180.0)


def mirror_poses(poses: torch.Tensor) -> torch.Tensor:
    """Left/right mirror of axis-angle poses ``(..., J, 3)`` (J >= 22, SMPL order): swap paired joints
    and negate the y and z axis-angle components (reflection x -> -x of the SMPL frame)."""
    out = poses.clone()
    for left, right in LEFT_RIGHT_PAIRS:
        out[..., left, :] = poses[..., right, :]
        out[..., right, :] = poses[..., left, :]
    out[..., 1:] = -out[..., 1:]
    return out
