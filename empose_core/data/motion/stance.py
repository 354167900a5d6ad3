"""Shared building blocks of the action generators: the T-pose, the neutral standing posture,
the T-pose intro/outro every clip has, segment timing, and channel row names.

Angles in radians, positions in metres (SMPL frame, ground y = 0).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from empose_core.data.motion.plan import State, Track
from empose_core.data.motion.skeleton import BodyGeometry, max_pelvis_height

D = math.pi / 180.0  # degrees -> radians

# Channel rows (SMPL joint index - 1) of a (21, 3) channel array.
L_HIP, R_HIP, SPINE1, L_KNEE, R_KNEE, SPINE2, L_ANKLE, R_ANKLE, SPINE3, L_TOE, R_TOE, NECK, L_COLLAR, \
    R_COLLAR, HEAD, L_SHOULDER, R_SHOULDER, L_ELBOW, R_ELBOW, L_WRIST, R_WRIST = range(21)
HIPS, KNEES, ANKLES, TOES = (L_HIP, R_HIP), (L_KNEE, R_KNEE), (L_ANKLE, R_ANKLE), (L_TOE, R_TOE)
COLLARS, ELBOWS, WRISTS = (L_COLLAR, R_COLLAR), (L_ELBOW, R_ELBOW), (L_WRIST, R_WRIST)
SPINE = (SPINE1, SPINE2, SPINE3)
SPINE_SPLIT = np.array([0.4, 0.3, 0.3])  # share of a trunk motion per spine joint (as the limits)

#: Peak min-jerk speed / mean speed.
MINJERK_PEAK = 1.875


@dataclass
class ActionContext:
    """Everything an action generator needs.

    ``num_frames``: frames of the whole clip (intro and outro included); ``speed``: tempo factor
    (segment durations are divided by it); ``amplitude``: scale of the motion ranges (1 = the
    nominal ranges; channels are clamped to the limits later anyway).
    """

    geom: BodyGeometry
    rng: np.random.Generator
    fps: float
    num_frames: int
    speed: float
    amplitude: float
    outro_frames: int = 0
    knee_soft: float = 6.0 * math.pi / 180.0  # knee flexion of relaxed standing (rad)

    def u(self, lo: float, hi: float) -> float:
        return float(self.rng.uniform(lo, hi))

    def frames(self, seconds: float) -> int:
        """Frames of a segment whose nominal length is ``seconds`` (scaled by the tempo), >= 1."""
        return max(1, int(round(seconds / self.speed * self.fps)))

    def move_frames(self, seconds: float, distance: float, cap: float) -> int:
        """Frames of a min-jerk move of ``distance`` rad with peak speed <= ``cap`` rad/s."""
        need = MINJERK_PEAK * abs(distance) / max(cap, 1e-6)
        return max(self.frames(seconds), int(math.ceil(need * self.fps)))

    def remaining(self, track: Track) -> int:
        """Frames left before the outro has to start."""
        return self.num_frames - track.num_frames - self.outro_frames

    def choice(self, options):
        return options[int(self.rng.integers(len(options)))]


def state_distance(a: State, b: State) -> float:
    """Largest angular change (rad) of any joint between two states (for speed caps)."""
    d = np.linalg.norm(b.ch - a.ch, axis=-1)
    d[[L_SHOULDER, R_SHOULDER]] = 0.0
    arm = []
    for s in range(2):
        de = b.arms[s, 0] - a.arms[s, 0]
        # turning the plane of a swing of angle e rotates the arm by 2 sin(e / 2) per radian
        dphi = (b.arms[s, 1] - a.arms[s, 1]) * 2.0 * math.sin(0.5 * max(a.arms[s, 0], b.arms[s, 0]))
        arm.append(math.hypot(de, dphi) + abs(b.arms[s, 2] - a.arms[s, 2]))
    return float(max(d.max(), max(arm), np.linalg.norm(b.root - a.root)))


def tpose_state(geom: BodyGeometry) -> State:
    """The T-pose standing on the ground: all channels at rest, arms horizontal, feet at rest."""
    ch = np.zeros((21, 3))
    arms = np.array([[90 * D, 90 * D, 0.0], [90 * D, 90 * D, 0.0]])
    return State(ch=ch, arms=arms, root=np.zeros(3), pelvis=geom.standing_pelvis(), foot_pos=geom.standing_feet(),
                 foot_yaw=np.zeros(2), foot_pitch=np.zeros(2))


def tpose_at(geom: BodyGeometry, feet: np.ndarray, yaw: float) -> State:
    """T-pose standing with the feet ``(2, 3)`` (assumed in the T-pose arrangement) and heading ``yaw``."""
    s = tpose_state(geom)
    c, sn = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, 0.0, sn], [0.0, 1.0, 0.0], [-sn, 0.0, c]])
    centre = feet.mean(axis=0)
    rest_centre = geom.standing_feet().mean(axis=0)
    s.pelvis = centre + rot @ (geom.standing_pelvis() - rest_centre)
    s.foot_pos = np.asarray(feet, dtype=np.float64).copy()
    s.root = np.array([yaw, 0.0, 0.0])
    s.foot_yaw = np.array([yaw, yaw])
    return s


def neutral_state(ctx: ActionContext, base: State) -> State:
    """Relaxed standing posture from ``base`` (feet, pelvis and heading kept): arms hanging slightly
    abducted, elbows a little bent, a subject-specific small trunk and head posture."""
    u = ctx.u
    s = base.copy()
    e = u(8, 14) * D
    s.arms = np.array([[e, 90 * D, u(-5, 10) * D], [e + u(-2, 2) * D, 90 * D, u(-5, 10) * D]])
    s.ch[L_ELBOW, 0] = u(8, 18) * D
    s.ch[R_ELBOW, 0] = s.ch[L_ELBOW, 0] + u(-3, 3) * D
    s.ch[[L_WRIST, R_WRIST], 0] = u(0, 10) * D
    s.ch[list(SPINE), 0] = u(-3, 5) * D * SPINE_SPLIT
    s.ch[[NECK, HEAD], 0] = u(-4, 6) * D / 2
    s.ch[[L_COLLAR, R_COLLAR], 0] = u(-3, 3) * D
    s.root[1] = u(-2, 4) * D
    # relaxed standing: knees a little bent (straight knees only in the T-pose)
    ctx.knee_soft = u(4, 8) * D
    s.pelvis[1] = min(s.pelvis[1], max_pelvis_height(ctx.geom, s, ctx.knee_soft))
    return s


def begin(ctx: ActionContext, start: State | None = None, arms_down: bool = True) -> tuple[Track, State]:
    """Start a clip: a T-pose hold (0.5-1 s) and, if ``arms_down``, a smooth transition (1-1.5 s) to
    the neutral posture. Reserves the outro (see :func:`finish`). Returns (track, neutral state)."""
    t0 = tpose_state(ctx.geom) if start is None else start
    track = Track(ctx.fps, t0, contact=(True, True), noise=0.25, geom=ctx.geom)
    secs = np.array([ctx.u(0.5, 1.0), ctx.u(1.0, 1.5), ctx.u(0.5, 1.0), ctx.u(1.0, 1.5)])
    budget = 0.8 * ctx.num_frames / ctx.fps  # very short clips get shorter holds and transitions
    if secs.sum() > budget:
        secs *= budget / secs.sum()
    hold_in, trans_in, hold_out, trans_out = (max(1, int(round(x * ctx.fps))) for x in secs)
    ctx.outro_frames = trans_out + hold_out
    ctx._outro = (trans_out, hold_out)  # type: ignore[attr-defined]
    track.hold(hold_in - 1, noise=0.25)
    neutral = neutral_state(ctx, t0)
    if arms_down:
        track.move(trans_in, neutral, noise=0.5)
    return track, neutral


def finish(ctx: ActionContext, track: Track, end: State | None = None) -> None:
    """Fill the frames left with a relaxed hold, then move to the T-pose (``end``; default: the
    T-pose above the current feet, facing the current root heading) and hold it to the last frame."""
    trans_out, hold_out = ctx._outro  # type: ignore[attr-defined]
    left = ctx.num_frames - track.num_frames - trans_out - hold_out
    if left > 0:
        track.hold(left)
    if end is None:
        end = tpose_at(ctx.geom, track.state.foot_pos, float(track.state.foot_yaw.mean()))
    track.move(trans_out, end, noise=0.5)
    track.hold(hold_out, noise=0.25)
    n = track.num_frames
    if n != ctx.num_frames:  # pragma: no cover - guarded by the generators' budgets
        raise AssertionError(f"plan has {n} frames, expected {ctx.num_frames}")


def trunk(state: State, flexion: float = 0.0, lateral_left: float = 0.0, rotation_left: float = 0.0) -> None:
    """Set the spine channels from total trunk angles (rad), split over spine1..3."""
    state.ch[list(SPINE), 0] = flexion * SPINE_SPLIT
    state.ch[list(SPINE), 1] = lateral_left * SPINE_SPLIT
    state.ch[list(SPINE), 2] = rotation_left * SPINE_SPLIT


def head(state: State, flexion: float = 0.0, lateral_left: float = 0.0, rotation_left: float = 0.0) -> None:
    """Set neck and head channels from total angles (rad), split 50/50."""
    for r in (NECK, HEAD):
        state.ch[r] = [flexion / 2, lateral_left / 2, rotation_left / 2]
