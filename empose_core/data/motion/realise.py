"""From a :class:`~empose_core.data.motion.plan.MotionPlan` to SMPL poses and translation.

Steps: naturalness noise (smooth, 1-3 deg per channel), pelvis height limited to what the planted
legs reach, analytic leg IK for both feet on every frame, channel offsets and clamping to the joint
limits, composition into local rotations, and the ground correction with the body model's sole
vertices (lowest foot point on y = 0 while a foot is on the ground, ballistic frames interpolated,
never below the ground).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from empose_core.data.motion.channels import clamp_channels, compose_channels, decompose_channels
from empose_core.data.motion.ground import ground_correction, lowest_points
from empose_core.data.motion.interpolation import gaussian_smooth, min_jerk, smooth_noise
from empose_core.data.motion.limits import CHANNEL_LOWER, CHANNEL_UPPER
from empose_core.data.motion.plan import MotionPlan
from empose_core.data.motion.skeleton import ANKLE, HIP, KNEE, BodyGeometry, foot_rotation_np, solve_leg_ik
from empose_core.data.motion.stance import ANKLES, HIPS, KNEES, L_SHOULDER, R_SHOULDER, TOES
from empose_core.rotations import euler_to_matrix, matrix_to_axis_angle, rotation_about_axis

_LEG_ROWS = (HIPS, KNEES, ANKLES)  # channel rows solved by IK, per (left, right)
_KNEE_MIN_REACH = 0.0  # rad; the straight leg is the longest (the T-pose must come out exact)


def _running_max(x: np.ndarray, radius: int) -> np.ndarray:
    out = x.copy()
    for k in range(1, radius + 1):
        out[k:] = np.maximum(out[k:], x[:-k])
        out[:-k] = np.maximum(out[:-k], x[k:])
    return out


def _air_envelope(contact: np.ndarray, ramp: float) -> np.ndarray:
    """``(T, 2)`` in [0, 1]: 0 while a foot is on the ground, rising smoothly to 1 over ``ramp``
    frames away from the nearest ground frame on either side (lift-off and touch-down)."""
    t = len(contact)
    idx = np.arange(t, dtype=np.float64)
    out = np.zeros((t, 2))
    for s in range(2):
        c = np.asarray(contact[:, s], dtype=bool)
        prev = np.maximum.accumulate(np.where(c, idx, -np.inf))  # last ground frame so far
        nxt = np.minimum.accumulate(np.where(c, idx, np.inf)[::-1])[::-1]  # next ground frame
        dist = np.minimum(idx - prev, nxt - idx)
        out[:, s] = min_jerk(np.minimum(dist, 1e9) / max(ramp, 1.0))
    return out


def add_noise(plan: MotionPlan, rng: np.random.Generator, noise_deg: tuple[float, float] = (1.0, 3.0)) -> MotionPlan:
    """Smooth Gaussian noise on every channel (std drawn per channel in ``noise_deg``), on the root
    orientation (a third of it) and as a few millimetres of postural sway of the pelvis while both
    feet stand. Leg channels get (a third of the) noise only while their foot is off the ground;
    planted legs move with the pelvis through the IK."""
    t, fps = plan.num_frames, plan.fps
    d = math.pi / 180.0
    amp = rng.uniform(noise_deg[0], noise_deg[1], size=(21, 3)) * d
    amp = np.minimum(amp, (CHANNEL_UPPER - CHANNEL_LOWER) / 8.0)  # small-range channels get less
    amp_arms = rng.uniform(noise_deg[0], noise_deg[1], size=(2, 3)) * d
    amp_root = rng.uniform(noise_deg[0], noise_deg[1], size=3) * d / 3.0
    sway = rng.uniform(0.002, 0.006, size=3) * np.array([1.0, 0.0, 1.0])
    n_ch = smooth_noise(rng, t, (21, 3), fps, rng.uniform(0.35, 0.7)) * amp
    n_arms = smooth_noise(rng, t, (2, 3), fps, rng.uniform(0.35, 0.7)) * amp_arms
    n_root = smooth_noise(rng, t, (3,), fps, rng.uniform(0.5, 1.0)) * amp_root
    n_pel = smooth_noise(rng, t, (3,), fps, rng.uniform(0.8, 1.5)) * sway
    noise = gaussian_smooth(plan.noise, 0.3 * fps)  # no jumps where the noise level changes
    scale = noise[:, None, None]
    # Root tilt and sway would bend the straight knees of a held T-pose: none below noise 0.25.
    body_noise = np.clip((noise - 0.25) / 0.75, 0.0, 1.0)
    free = _air_envelope(plan.contact, 0.3 * fps)  # (T, 2): 0 on the ground and at lift-off/touch-down
    leg_scale = np.ones((t, 21))
    for rows in _LEG_ROWS + (TOES,):
        for side in range(2):
            leg_scale[:, rows[side]] = 0.3 * free[:, side]  # a free foot must still clear the ground
    ch = plan.ch + n_ch * scale * leg_scale[..., None]
    both = gaussian_smooth(plan.contact.all(axis=1).astype(np.float64), 0.2 * fps)
    pelvis = plan.pelvis + n_pel * (body_noise * both)[:, None]
    plan2 = MotionPlan(fps=plan.fps, ch=ch, arms=plan.arms + n_arms * scale, root=plan.root + n_root * body_noise[:, None],
                       pelvis=pelvis, foot_pos=plan.foot_pos, foot_yaw=plan.foot_yaw, foot_pitch=plan.foot_pitch,
                       contact=plan.contact, noise=plan.noise, info=plan.info)
    return plan2


def _foot_rot(plan: MotionPlan, side: int) -> torch.Tensor:
    yaw = torch.as_tensor(plan.foot_yaw[:, side], dtype=torch.float64)
    pitch = torch.as_tensor(plan.foot_pitch[:, side], dtype=torch.float64)
    return euler_to_matrix(torch.stack([yaw, pitch, torch.zeros_like(yaw)], -1), "YXZ")


def limit_pelvis_height(plan: MotionPlan, geom: BodyGeometry) -> np.ndarray:
    """Pelvis heights ``(T,)``: the planned ones, lowered where a foot target (planted or in the air)
    could not be reached with a straight leg (smoothed, so the pelvis never jerks)."""
    root_rot = euler_to_matrix(torch.as_tensor(plan.root, dtype=torch.float64), "YXZ").numpy()
    j = geom.joints
    y = plan.pelvis[:, 1].copy()
    limit = np.full_like(y, np.inf)
    for side in range(2):
        a = j[KNEE[side]] - j[HIP[side]]
        b = j[ANKLE[side]] - j[KNEE[side]]
        rb = rotation_about_axis("x", torch.tensor(_KNEE_MIN_REACH, dtype=torch.float64)).numpy() @ b
        reach = float(np.linalg.norm(a + rb))
        hip_off = root_rot @ (j[HIP[side]] - j[0])  # (T, 3)
        frot = _foot_rot(plan, side).numpy()
        ankle = plan.foot_pos[:, side] + frot @ (j[ANKLE[side]] - geom.foot_ref_rest[side])
        dxz = np.hypot(plan.pelvis[:, 0] + hip_off[:, 0] - ankle[:, 0], plan.pelvis[:, 2] + hip_off[:, 2] - ankle[:, 2])
        ymax = ankle[:, 1] + np.sqrt(np.maximum(reach * reach - dxz * dxz, 0.0)) - hip_off[:, 1]
        limit = np.minimum(limit, ymax)
    over = np.maximum(y - limit, 0.0)
    r = max(1, int(round(0.05 * plan.fps)))
    over = gaussian_smooth(_running_max(over, 2 * r), r)
    return y - over


def _solve_legs(plan: MotionPlan, geom: BodyGeometry, root_rot: torch.Tensor, pel_t: torch.Tensor) -> torch.Tensor:
    """Leg IK for both feet on every frame -> channels ``(T, 21, 3)`` (only the leg rows are set)."""
    dt = torch.float64
    legs = torch.eye(3, dtype=dt).repeat(plan.num_frames, 21, 1, 1)
    for side in range(2):
        hip, knee, ankle = solve_leg_ik(geom, side, root_rot, pel_t, torch.as_tensor(plan.foot_pos[:, side], dtype=dt),
                                        _foot_rot(plan, side))
        legs[:, HIPS[side]] = hip
        legs[:, KNEES[side]] = rotation_about_axis("x", knee)
        legs[:, ANKLES[side]] = ankle
    return decompose_channels(legs)


def _heels_up(plan: MotionPlan, geom: BodyGeometry, extra: np.ndarray) -> MotionPlan:
    """Pitch feet (heel up) by ``extra`` ``(T, 2)`` rad more about their toe joints; the toes stay flat."""
    feet = plan.foot_pos.copy()
    pitch = plan.foot_pitch + extra
    ch = plan.ch.copy()
    for side in range(2):
        off = geom.toe_rest[side] - geom.foot_ref_rest[side]
        r0 = foot_rotation_np(plan.foot_yaw[:, side], plan.foot_pitch[:, side])
        toe = plan.foot_pos[:, side] + r0 @ off
        r1 = foot_rotation_np(plan.foot_yaw[:, side], pitch[:, side])
        feet[:, side] = toe - r1 @ off
        ch[:, TOES[side], 0] += extra[:, side]
    return MotionPlan(fps=plan.fps, ch=ch, arms=plan.arms, root=plan.root, pelvis=plan.pelvis, foot_pos=feet,
                      foot_yaw=plan.foot_yaw, foot_pitch=pitch, contact=plan.contact, noise=plan.noise, info=plan.info)


def realise(plan: MotionPlan, geom: BodyGeometry, model, betas: torch.Tensor | None) -> dict:
    """Poses and translation of a plan (noise already added).

    Returns a dict with ``poses`` ``(T, 22, 3)`` float64 axis-angle (root + 21 body joints, local),
    ``trans`` ``(T, 3)`` float64 (SMPL trans: pelvis = trans + J0(betas)), ``min_foot_y`` ``(T,)``
    lowest sole point after the ground correction, ``channels`` ``(T, 21, 3)`` (clamped) and
    ``clamp_excess`` ``(T, 21)`` (rad) how far each joint was outside its limits before clamping.
    """
    t = plan.num_frames
    dt = torch.float64
    pelvis = plan.pelvis.copy()
    pelvis[:, 1] = limit_pelvis_height(plan, geom)
    root_rot = euler_to_matrix(torch.as_tensor(plan.root, dtype=dt), "YXZ")
    pel_t = torch.as_tensor(pelvis, dtype=dt)
    leg_ch = _solve_legs(plan, geom, root_rot, pel_t)
    # A planted foot whose ankle would have to dorsiflex past the limit rises onto its toes instead
    # (pivoting about the toe joint, so its contact does not move), as people do; then solve again.
    dorsi_max = float(CHANNEL_UPPER[ANKLES[0], 0]) - math.radians(3.0)
    raise_by = np.zeros((t, 2))
    for side in range(2):
        over = np.maximum(leg_ch[:, ANKLES[side], 0].numpy() - dorsi_max, 0.0) * plan.contact[:, side]
        r = max(1, int(round(0.05 * plan.fps)))
        raise_by[:, side] = gaussian_smooth(_running_max(over, 2 * r), r) * plan.contact[:, side]
    if raise_by.max() > 1e-4:
        plan = _heels_up(plan, geom, raise_by)
        leg_ch = _solve_legs(plan, geom, root_rot, pel_t)
    ch = torch.as_tensor(plan.ch, dtype=dt).clone()
    for rows in _LEG_ROWS:
        for side in range(2):
            ch[:, rows[side]] = ch[:, rows[side]] + leg_ch[:, rows[side]]
    arms = torch.as_tensor(plan.arms, dtype=dt)
    for side, row in enumerate((L_SHOULDER, R_SHOULDER)):
        e, az, tw = arms[:, side].unbind(-1)
        ch[:, row] = torch.stack([e * torch.cos(az), e * torch.sin(az), tw], -1)
    clamped = clamp_channels(ch)
    excess = (clamped - ch).abs().amax(dim=-1)  # (T, 21) how far the limits had to pull
    ch = clamped
    local = compose_channels(ch)
    poses = torch.cat([matrix_to_axis_angle(root_rot)[:, None], matrix_to_axis_angle(local)], dim=1)
    j0 = torch.as_tensor(geom.joints[0], dtype=dt)
    trans = pel_t - j0
    soles = np.concatenate(geom.sole_ids)
    b = None if betas is None else betas.to(model.dtype)
    min_y = lowest_points(model, poses.to(model.dtype), b, trans.to(model.dtype), soles).double().numpy()
    dy = ground_correction(min_y, plan.contact.any(axis=1))
    trans[:, 1] += torch.as_tensor(dy, dtype=dt)
    return {"poses": poses.numpy(), "trans": trans.numpy(), "min_foot_y": min_y + dy, "channels": ch.numpy(),
            "clamp_excess": excess.numpy()}
