"""The procedural motion generator's entry point: :func:`generate_motion` -> :class:`MotionClip`.

A clip is one action of the EM-POSE test protocol (supplement Tab. 9) performed by a random virtual
subject: SMPL(-H) body poses at 60 fps in SMPL's frame (y up, facing +z at heading 0, +x = the
subject's left), the ground at y = 0, starting and ending with a T-pose hold.

Randomness: everything comes from ``numpy.random.default_rng`` streams derived from ``seed``
(never the global state), so the same arguments give byte-identical arrays. The subject (betas)
and the clip parameters (mirror, speed, amplitude, heading) depend on the seed only, not on the
action: the same seed is the same virtual subject in every action, as in the real protocol where
each participant performs all actions.
"""
from __future__ import annotations

import math
import numbers
from dataclasses import dataclass, field

import numpy as np
import torch

from empose_core.data.motion.actions_lower import (plan_jumping_jacks, plan_lower_body, plan_lunges,
                                                   plan_sitting)
from empose_core.data.motion.actions_upper import (plan_arms, plan_arms_fast, plan_calibration,
                                                   plan_head_and_shoulders)
from empose_core.data.motion.realise import add_noise, realise
from empose_core.data.motion.skeleton import body_geometry
from empose_core.data.motion.stance import ActionContext
from empose_core.data.motion.walking import plan_walking
from empose_core.errors import InputError

#: The action types of the EM-POSE test protocol, with their generators.
ACTIONS: dict[str, object] = {
    "arms": plan_arms,
    "arms_fast": plan_arms_fast,
    "calibration": plan_calibration,
    "head_and_shoulders": plan_head_and_shoulders,
    "jumping_jacks": plan_jumping_jacks,
    "lower_body": plan_lower_body,
    "lunges": plan_lunges,
    "sitting": plan_sitting,
    "walking": plan_walking,
}
ACTION_NAMES: tuple[str, ...] = tuple(ACTIONS)

#: Default clip length per action (s): the per-participant mean of the EM-POSE test set (supplement
#: Tab. 9 minutes / 5 participants), i.e. proportional to Tab. 9.
DEFAULT_DURATIONS_S: dict[str, float] = {
    "arms": 94.0, "arms_fast": 48.0, "calibration": 25.0, "head_and_shoulders": 63.0,
    "jumping_jacks": 13.0, "lower_body": 49.0, "lunges": 31.0, "sitting": 62.0, "walking": 56.0,
}
MIN_DURATION_S = 4.0
NUM_BETAS = 10
SPEED_RANGE = (0.7, 1.4)
AMPLITUDE_RANGE = (0.75, 1.0)
BETA_CLIP = 2.5

# SMPL-H: 22 body joints + 2 x 15 finger joints.
_SMPLH_POSE_WIDTH = 156


@dataclass
class MotionClip:
    """One generated clip.

    Attributes:
        poses: ``(T, 22, 3)`` float32 axis-angle (rad): root orientation + 21 body joints in SMPL
            order, local rotations relative to SMPL's T-pose rest (world-aligned joint frames).
        trans: ``(T, 3)`` float32 metres, SMPL trans: pelvis = trans + J0(betas) of the body model
            used; the ground is y = 0.
        betas: ``(10,)`` float32 shape of the body model used (the default model's betas are its own
            PCA coefficients, not SMPL betas).
        fps: frames per second (60.0 by default).
        action: canonical action name (see :data:`ACTION_NAMES`).
        seed: the seed that generated it.
        subject: free-form subject label (``'synthetic-<seed>'``).
        mirrored: True if the clip was left/right reflected.
        contacts: ``(T, 2)`` bool, left/right foot on the ground (stance phases).
        info: generator parameters (speed, amplitude, heading in rad, body model name, ...).
    """

    poses: np.ndarray
    trans: np.ndarray
    betas: np.ndarray
    fps: float
    action: str
    seed: int
    subject: str | None = None
    mirrored: bool = False
    contacts: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration_s(self) -> float:
        return self.num_frames / self.fps

    def poses_smplh(self) -> np.ndarray:
        """``(T, 156)`` float32 AMASS-style SMPL-H pose vector: root 3 + body 63 + flat hands (zeros) 90."""
        out = np.zeros((self.num_frames, _SMPLH_POSE_WIDTH), dtype=np.float32)
        out[:, :66] = self.poses.reshape(self.num_frames, 66)
        return out


def _check_number(name: str, value, lo: float, hi: float) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(float(value)):
        raise InputError(f"{name}={value!r}: expected a finite number")
    v = float(value)
    if not lo <= v <= hi:
        raise InputError(f"{name}={v}: out of range [{lo}, {hi}]")
    return v


def _check_betas(betas, num: int) -> np.ndarray:
    b = np.asarray(betas.detach().cpu().numpy() if isinstance(betas, torch.Tensor) else betas, dtype=np.float64)
    if b.ndim != 1 or b.size > num or b.size == 0:
        raise InputError(f"betas: expected a 1-D array of at most {num} values, got shape {b.shape}")
    if not np.isfinite(b).all():
        raise InputError("betas: contains NaN or inf values")
    out = np.zeros(num)
    out[:b.size] = b
    return out


def generate_motion(action: str, duration_s: float | None = None, fps: float = 60.0, seed: int = 0,
                    betas=None, body_model=None, mirror: bool | None = None, speed: float | None = None,
                    amplitude: float | None = None, heading: float | None = None) -> MotionClip:
    """Generate one clip of ``action``.

    Args:
        action: one of :data:`ACTION_NAMES` (``arms``, ``arms_fast``, ``calibration``,
            ``head_and_shoulders``, ``jumping_jacks``, ``lower_body``, ``lunges``, ``sitting``, ``walking``).
        duration_s: clip length in seconds (>= 4); None = :data:`DEFAULT_DURATIONS_S` of the action.
            The clip has ``round(duration_s * fps)`` frames.
        fps: frame rate (10..240 Hz).
        seed: non-negative integer; the same arguments give byte-identical output.
        betas: ``(K,)`` subject shape, K <= 10 (zero-padded); None = N(0, I) clipped to +-2.5.
        body_model: an ``empose_core.bodymodel.BodyModel`` (>= 22 joints); None = ``default_body_model()``.
            Ground contact and the leg IK use its skeleton and foot vertices.
        mirror: left/right reflection; None = random (p = 0.5).
        speed: tempo factor in [0.5, 2] (1.4 = 40 % faster); None = uniform in [0.7, 1.4].
        amplitude: range-of-motion factor in [0.3, 1.2]; None = uniform in [0.75, 1.0].
        heading: yaw of the whole clip about +y (rad); None = uniform in [-pi, pi).

    Returns:
        :class:`MotionClip` (float32 arrays).

    Raises:
        InputError: unknown action (the message lists the valid ones) or an argument out of range.
    """
    if not isinstance(action, str) or action not in ACTIONS:
        raise InputError(f"action={action!r}: unknown action; valid actions are {', '.join(ACTION_NAMES)}")
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or int(seed) < 0:
        raise InputError(f"seed={seed!r}: expected a non-negative integer")
    seed = int(seed)
    fps = _check_number("fps", fps, 10.0, 240.0)
    duration_s = DEFAULT_DURATIONS_S[action] if duration_s is None else _check_number("duration_s", duration_s,
                                                                                       MIN_DURATION_S, 3600.0)
    num_frames = int(round(duration_s * fps))

    # Clip parameters: drawn unconditionally in a fixed order so that overriding one keeps the others.
    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    rand_betas = np.clip(rng.standard_normal(NUM_BETAS), -BETA_CLIP, BETA_CLIP)
    rand_mirror = bool(rng.random() < 0.5)
    rand_speed = float(rng.uniform(*SPEED_RANGE))
    rand_amp = float(rng.uniform(*AMPLITUDE_RANGE))
    rand_heading = float(rng.uniform(-math.pi, math.pi))
    b = rand_betas if betas is None else _check_betas(betas, NUM_BETAS)
    mirror = rand_mirror if mirror is None else bool(mirror)
    speed = rand_speed if speed is None else _check_number("speed", speed, 0.5, 2.0)
    amplitude = rand_amp if amplitude is None else _check_number("amplitude", amplitude, 0.3, 1.2)
    heading = rand_heading if heading is None else _check_number("heading", heading, -1e3, 1e3)

    if body_model is None:
        from empose_core.bodymodel import default_body_model
        body_model = default_body_model(num_betas=NUM_BETAS)
    if getattr(body_model, "num_joints", 0) < 22:
        raise InputError(f"body_model: needs at least the 22 SMPL body joints, has {getattr(body_model, 'num_joints', 0)}")
    nb = min(NUM_BETAS, int(body_model.num_betas))
    b[nb:] = 0.0  # a model with fewer shape components ignores the rest; keep the clip consistent
    betas_t = torch.as_tensor(b[:nb], dtype=body_model.dtype, device=body_model.device) if nb > 0 else None

    action_id = ACTION_NAMES.index(action) + 1
    rng_plan = np.random.default_rng(np.random.SeedSequence([seed, action_id, 1]))
    rng_noise = np.random.default_rng(np.random.SeedSequence([seed, action_id, 2]))
    geom = body_geometry(body_model, betas_t)
    ctx = ActionContext(geom=geom, rng=rng_plan, fps=fps, num_frames=num_frames, speed=speed, amplitude=amplitude)
    plan = add_noise(ACTIONS[action](ctx), rng_noise)  # noise first: a mirrored clip mirrors it too
    if mirror:
        plan = plan.mirrored()
    plan = plan.rotated(heading)
    out = realise(plan, geom, body_model, betas_t)
    info = {"speed": speed, "amplitude": amplitude, "heading": heading, "body_model": body_model.data.name,
            "min_foot_y": float(out["min_foot_y"].min()),
            "clamped_frames": float((out["clamp_excess"].max(axis=1) > math.radians(2.0)).mean())}
    info.update({k: v for k, v in plan.info.items() if k != "action"})
    return MotionClip(poses=out["poses"].astype(np.float32), trans=out["trans"].astype(np.float32),
                      betas=b.astype(np.float32), fps=fps, action=action, seed=seed, subject=f"synthetic-{seed}",
                      mirrored=mirror, contacts=plan.contact.copy(), info=info)
