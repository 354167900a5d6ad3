"""``walking``: a footstep-driven gait generator (walking across the room and turning round, side
steps, and side steps crossing one leg over the other).

Every step is planned as a footstep (foot, lift-off time, landing time, target position and yaw);
the frames are then rendered from the footsteps:

* stance (foot on the ground, ``contact``): the foot stays exactly where it landed. Forward steps
  roll over the foot: heel strike with the toes up (pivot = heel), foot flat, heel rise (pivot =
  the toe joint, toes kept flat on the ground by extending the toe joint), so the contact point
  never slides;
* swing: the foot reference point moves from lift-off to landing on a minimum-jerk path with a
  clearance bump (and around the other foot when crossing over), the foot pitch going from
  push-off to heel strike;
* pelvis: between the feet, swayed a third of the way towards the supporting foot, smoothed;
  height = the standing height lowered a little, then limited to what the legs reach (the dip
  in double support appears by itself); yaw follows the feet, plus the pelvis rotation
  (+-4-6 deg, the side of the forward foot leading) and obliquity (+-3-5 deg); trunk counter-rotation,
  the head keeps looking along the path; arms swing in anti-phase with the legs.

Planned at heading 0 (forward = +z); every segment starts and ends standing with the feet in the
T-pose arrangement, so segments chain and the clip ends in a T-pose.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from empose_core.data.motion.actions_upper import fill
from empose_core.data.motion.interpolation import gaussian_smooth, min_jerk
from empose_core.data.motion.plan import MotionPlan, State, Track
from empose_core.data.motion.skeleton import BodyGeometry, foot_rotation_np
from empose_core.data.motion.stance import (D, ELBOWS, HEAD, NECK, SPINE, SPINE_SPLIT, TOES, ActionContext, begin,
                                            finish)


@dataclass
class Step:
    """One footstep: ``side`` lifts at ``t0`` and lands at ``t1`` (s, segment time) at ``pos`` with
    ``yaw``. ``kind``: 'walk' (heel-toe roll), 'flat' (side/turn steps), 'cross_front'/'cross_back'."""

    side: int
    t0: float
    t1: float
    pos: np.ndarray
    yaw: float
    kind: str = "walk"
    lift: float = 0.05


def _rot_y(yaw: float) -> np.ndarray:
    c, s = math.cos(yaw), math.sin(yaw)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


def _stand_feet(geom: BodyGeometry, centre: np.ndarray, yaw: float) -> np.ndarray:
    """Feet reference points ``(2, 3)`` in the T-pose arrangement around a centre, facing ``yaw``."""
    rest = geom.standing_feet()
    mid = rest.mean(axis=0)
    r = _rot_y(yaw)
    out = np.stack([centre + r @ (rest[s] - mid) for s in range(2)])
    out[:, 1] = rest[:, 1]
    return out


class Gait:
    """Collects footsteps of one segment and renders them into dense plan arrays."""

    def __init__(self, ctx: ActionContext, start: State) -> None:
        self.ctx = ctx
        self.g = ctx.geom
        self.start = start
        self.steps: list[Step] = []
        self.t = 0.0  # planning clock (s)
        self.feet = start.foot_pos.copy()
        self.yaw = start.foot_yaw.copy()
        self.heel_strike = ctx.u(6, 12) * D
        self.toe_off = ctx.u(25, 38) * D

    def add(self, side: int, duration: float, pos: np.ndarray, yaw: float, kind: str = "walk",
            lift: float = 0.05, overlap: float = 0.0) -> None:
        """Swing ``side`` for ``duration`` s, starting ``overlap`` s after the previous landing."""
        t0 = self.t + overlap
        self.steps.append(Step(side, t0, t0 + duration, np.asarray(pos, dtype=np.float64), float(yaw), kind, lift))
        self.t = t0 + duration
        self.feet[side] = pos
        self.yaw[side] = yaw

    # -------------------------------------------------------------------------- rendering
    def render(self, settle: float) -> tuple[dict, np.ndarray]:
        ctx = self.ctx
        fps = ctx.fps
        n = max(1, int(round((self.t + settle) * fps)))
        t = np.arange(1, n + 1) / fps
        feet = np.broadcast_to(self.start.foot_pos, (n, 2, 3)).copy()
        yaw = np.broadcast_to(self.start.foot_yaw, (n, 2)).copy()
        pitch = np.zeros((n, 2))
        toe_ch = np.zeros((n, 2))
        contact = np.ones((n, 2), dtype=bool)
        for side in range(2):
            steps = [s for s in self.steps if s.side == side]
            pos, yw, kind_prev = self.start.foot_pos[side].copy(), float(self.start.foot_yaw[side]), "flat"
            land_t = -1.0
            for k, st in enumerate(steps):
                # stance from the previous landing to this lift-off (roll if walking)
                m = (t > land_t) & (t <= st.t0)
                self._stance(side, t[m], land_t, st.t0, pos, yw, kind_prev, st.kind, feet, yaw, pitch, toe_ch,
                             np.flatnonzero(m))
                # swing
                m = (t > st.t0) & (t <= st.t1)
                idx = np.flatnonzero(m)
                if len(idx):
                    self._swing(side, t[idx], st, pos, yw, kind_prev, feet, yaw, pitch, toe_ch, idx)
                    contact[idx, side] = False
                pos, yw, kind_prev, land_t = st.pos.copy(), st.yaw, st.kind, st.t1
            m = t > land_t
            self._stance(side, t[m], land_t, np.inf, pos, yw, kind_prev, "flat", feet, yaw, pitch, toe_ch,
                         np.flatnonzero(m))
        return self._body(t, feet, yaw, pitch, toe_ch, contact), contact

    def _pivot_f(self, side: int, pivot_rest: np.ndarray, pivot_world: np.ndarray, yaw: np.ndarray,
                 pitch: np.ndarray) -> np.ndarray:
        r = foot_rotation_np(yaw, pitch)
        return pivot_world[None] + r @ (self.g.foot_ref_rest[side] - pivot_rest)

    def _stance(self, side, tt, t_land, t_lift, pos, yw, kind_in, kind_out, feet, yaw, pitch, toe_ch, idx) -> None:
        if len(idx) == 0:
            return
        g = self.g
        feet[idx, side] = pos
        yaw[idx, side] = yw
        r0 = foot_rotation_np(np.array(yw), np.array(0.0))
        heel_w = pos + r0 @ (g.heel_rest[side] - g.foot_ref_rest[side])
        toe_w = pos + r0 @ (g.toe_rest[side] - g.foot_ref_rest[side])
        dur = (t_lift - max(t_land, 0.0)) if np.isfinite(t_lift) else np.inf
        if kind_in == "walk" and np.isfinite(t_land) and t_land >= 0:
            # heel rocker: toes up at heel strike, lowered about the heel within ~0.12 s
            th = min(0.12, 0.3 * dur) if np.isfinite(dur) else 0.12
            m = tt < t_land + th
            if m.any():
                u = (tt[m] - t_land) / th
                p = -self.heel_strike * (1.0 - min_jerk(u))
                feet[idx[m], side] = self._pivot_f(side, g.heel_rest[side], heel_w, np.full(m.sum(), yw), p)
                pitch[idx[m], side] = p
        if kind_out == "walk" and np.isfinite(t_lift):
            # heel rise about the toe joint during the last ~45 % of the stance
            tr_ = min(0.45 * dur, 0.35)
            m = tt > t_lift - tr_
            if m.any():
                u = (tt[m] - (t_lift - tr_)) / tr_
                p = self.toe_off * min_jerk(u)
                feet[idx[m], side] = self._pivot_f(side, g.toe_rest[side], toe_w, np.full(m.sum(), yw), p)
                pitch[idx[m], side] = p
                toe_ch[idx[m], side] = p
        elif kind_out in ("flat", "cross_front", "cross_back") and np.isfinite(t_lift):
            tr_ = min(0.3 * dur, 0.2)
            m = tt > t_lift - tr_
            if m.any():
                u = (tt[m] - (t_lift - tr_)) / tr_
                p = 8 * D * min_jerk(u)
                feet[idx[m], side] = self._pivot_f(side, g.toe_rest[side], toe_w, np.full(m.sum(), yw), p)
                pitch[idx[m], side] = p
                toe_ch[idx[m], side] = p

    def _swing(self, side, tt, st: Step, pos, yw, kind_prev, feet, yaw, pitch, toe_ch, idx) -> None:
        g = self.g
        u = (tt - st.t0) / (st.t1 - st.t0)
        s = min_jerk(u)
        p0 = self.toe_off if st.kind == "walk" else 8 * D
        p1 = -self.heel_strike if st.kind == "walk" else 0.0
        r0 = foot_rotation_np(np.array(yw), np.array(p0))
        toe_w0 = pos + foot_rotation_np(np.array(yw), np.array(0.0)) @ (g.toe_rest[side] - g.foot_ref_rest[side])
        f0 = toe_w0 + r0 @ (g.foot_ref_rest[side] - g.toe_rest[side])
        r1 = foot_rotation_np(np.array(st.yaw), np.array(p1))
        heel_w1 = st.pos + foot_rotation_np(np.array(st.yaw), np.array(0.0)) @ (g.heel_rest[side] - g.foot_ref_rest[side])
        f1 = heel_w1 + r1 @ (g.foot_ref_rest[side] - g.heel_rest[side]) if st.kind == "walk" else st.pos.copy()
        path = f0[None] + (f1 - f0)[None] * s[:, None]
        path[:, 1] += st.lift * np.sin(np.pi * u) ** 2
        if st.kind in ("cross_front", "cross_back"):
            fwd = np.array([math.sin(st.yaw), 0.0, math.cos(st.yaw)])
            path += (1.0 if st.kind == "cross_front" else -1.0) * 0.12 * np.sin(np.pi * u)[:, None] * fwd[None]
        feet[idx, side] = path
        yaw[idx, side] = yw + (st.yaw - yw) * s
        # pitch: push-off -> slightly toes-down -> heel strike
        pm = p0 + (p1 - p0) * min_jerk(np.clip(u / 0.85, 0, 1))
        pitch[idx, side] = pm
        toe_ch[idx, side] = p0 * (1.0 - min_jerk(np.clip(u / 0.4, 0, 1)))

    # ------------------------------------------------------------------------------- body
    def _body(self, t, feet, yaw, pitch, toe_ch, contact) -> dict:
        ctx, g = self.ctx, self.g
        fps = ctx.fps
        n = len(t)
        st = self.start
        # support weights: 1 on the stance foot, shared in double support
        w = contact.astype(np.float64)
        w = w / np.maximum(w.sum(axis=1, keepdims=True), 1.0)
        w[w.sum(axis=1) == 0] = 0.5
        mean = feet.mean(axis=1)
        support = (w[:, :, None] * feet).sum(axis=1)
        centre = mean + 0.33 * (support - mean)
        centre = gaussian_smooth(centre, 0.12 * fps)
        heading = np.unwrap(yaw.mean(axis=1))
        heading = gaussian_smooth(heading, 0.2 * fps)
        rest_mid = g.standing_feet().mean(axis=0)
        off = g.standing_pelvis() - rest_mid
        pelvis = np.empty((n, 3))
        for i in range(n):
            pelvis[i] = centre[i] + _rot_y(heading[i]) @ off
        pelvis[:, 1] = st.pelvis[1] - self.drop * self._moving(contact, fps)
        # local foot offsets along the heading (for rotation, arm swing)
        fwd = np.stack([np.sin(heading), np.zeros(n), np.cos(heading)], -1)
        dz = ((feet[:, 0] - feet[:, 1]) * fwd).sum(-1)  # left foot ahead of the right (m)
        step = max(self.step_len, 0.2)
        phase = np.clip(dz / step, -1.0, 1.0)
        phase = gaussian_smooth(phase, 0.06 * fps)
        root = np.zeros((n, 3))
        root[:, 0] = heading - self.pelvis_rot * phase  # left foot forward -> pelvis turned to the right
        root[:, 1] = self.lean * self._moving(contact, fps)
        oblique = gaussian_smooth(w[:, 0] - w[:, 1], 0.08 * fps)
        root[:, 2] = self.obliquity * oblique
        ch = np.broadcast_to(st.ch, (n, 21, 3)).copy()
        arms = np.broadcast_to(st.arms, (n, 2, 3)).copy()
        ch[:, list(TOES), 0] = toe_ch
        # trunk counter-rotation and a head that keeps looking along the path
        counter = 0.6 * self.pelvis_rot * phase
        for r, f in zip(SPINE, SPINE_SPLIT):
            ch[:, r, 2] = st.ch[r, 2] + counter * f
        for r in (NECK, HEAD):
            ch[:, r, 2] = st.ch[r, 2] + 0.5 * (self.pelvis_rot * phase - counter)
        # arm swing: the left arm forward when the right foot is forward
        swing = self.arm_swing * (-phase)
        for side in range(2):
            sgn = 1.0 if side == 0 else -1.0
            e0, az0 = st.arms[side, 0], st.arms[side, 1]
            flex = e0 * math.cos(az0) + sgn * swing + self.arm_bias
            abd = e0 * math.sin(az0)
            arms[:, side, 0] = np.hypot(flex, abd)
            arms[:, side, 1] = np.arctan2(abd, flex)
            ch[:, ELBOWS[side], 0] = st.ch[ELBOWS[side], 0] + self.elbow * np.clip(sgn * swing / max(self.arm_swing, 1e-6), 0, 1) \
                + self.elbow_base * self._moving(contact, fps)
        return {"ch": ch, "arms": arms, "root": root, "pelvis": pelvis, "foot_pos": feet, "foot_yaw": yaw,
                "foot_pitch": pitch}

    def _moving(self, contact: np.ndarray, fps: float) -> np.ndarray:
        """0 while standing, 1 while stepping (smoothed), exactly 0 at both ends of the segment."""
        air = (~contact).any(axis=1).astype(np.float64)
        spread = np.convolve(air, np.ones(int(fps)) / fps, mode="same") > 0
        m = np.clip(gaussian_smooth(spread.astype(np.float64), 0.25 * fps), 0.0, 1.0)
        n = len(m)
        i = np.arange(1, n + 1, dtype=np.float64)
        ramp = int(0.4 * fps)
        return m * min_jerk(i / ramp) * min_jerk((n - i) / ramp)

    def configure(self, step_len: float, drop: float, pelvis_rot: float, obliquity: float, lean: float,
                  arm_swing: float, elbow: float, elbow_base: float, arm_bias: float = 0.0) -> None:
        self.step_len, self.drop, self.pelvis_rot, self.obliquity, self.lean = step_len, drop, pelvis_rot, obliquity, lean
        self.arm_swing, self.elbow, self.elbow_base, self.arm_bias = arm_swing, elbow, elbow_base, arm_bias


# --------------------------------------------------------------------------------- segments
def _gait_style(ctx: ActionContext, gait: Gait, step_len: float, speed: float) -> None:
    s = min(1.0, speed / 1.3)
    gait.configure(step_len=step_len, drop=ctx.u(0.02, 0.035), pelvis_rot=ctx.u(4, 6) * D * s,
                   obliquity=ctx.u(3, 5) * D * s, lean=ctx.u(1, 4) * D * s, arm_swing=ctx.u(20, 30) * D * s,
                   elbow=ctx.u(10, 20) * D * s, elbow_base=ctx.u(5, 12) * D, arm_bias=ctx.u(-3, 5) * D)


def walk_across(ctx: ActionContext, tr: Track, neutral: State) -> None:
    """Walk 3.5-6 m along a gently curving path, stop, turn round (90-180 deg) on the spot."""
    g = ctx.geom
    st = tr.state
    scale = g.leg_length / 0.85
    cadence = min(135.0, max(80.0, ctx.u(95, 120) * ctx.speed))  # steps / min
    t_step = 60.0 / cadence
    step_len = min(ctx.u(0.55, 0.75) * scale * ctx.amplitude ** 0.5, 1.5 * t_step)  # <= 1.5 m/s
    speed = step_len / t_step
    dist = ctx.u(3.5, 6.0)
    n_steps = max(3, int(round(dist / step_len)))
    half_w = ctx.u(0.05, 0.08)
    toe_out = ctx.u(3, 8) * D
    gait = Gait(ctx, st)
    _gait_style(ctx, gait, step_len, speed)
    heading = float(st.foot_yaw.mean())
    centre = st.foot_pos.mean(axis=0)
    centre[1] = 0.0
    curv = ctx.u(-4, 4) * D
    swing_t, ds = 0.8 * t_step, 0.2 * t_step
    side = int(ctx.rng.integers(2))
    path_pos = centre.copy()
    for k in range(n_steps):
        heading += curv * (1.0 if k > 0 else 0.0)
        fwd = np.array([math.sin(heading), 0.0, math.cos(heading)])
        left = np.array([math.cos(heading), 0.0, -math.sin(heading)])
        path_pos = path_pos + fwd * step_len * (0.5 if k == 0 else 1.0)  # the first step is a half step
        lat = half_w if side == 0 else -half_w
        yaw = heading + (toe_out if side == 0 else -toe_out)
        gait.add(side, swing_t if k else swing_t * 1.1, path_pos + left * lat, yaw, "walk",
                 lift=ctx.u(0.03, 0.05), overlap=ds if k else 0.5)
        side = 1 - side
    # closing step: the trailing foot lands beside the other in the standing arrangement
    other = 1 - side
    stand = _stand_feet(g, _centre_for(g, gait.feet[other], other, heading), heading)
    gait.add(side, swing_t, stand[side], heading, "walk", lift=ctx.u(0.03, 0.05), overlap=ds)
    # the last standing foot re-aligns its yaw/position with a small flat step if needed
    if abs(gait.yaw[other] - heading) > 1e-6 or np.linalg.norm(gait.feet[other] - stand[other]) > 1e-6:
        gait.add(other, ctx.u(0.5, 0.7), stand[other], heading, "flat", lift=0.03, overlap=ctx.u(0.15, 0.3))
    # turn round on the spot
    turn = ctx.choice([1.0, -1.0]) * ctx.u(90, 180) * D
    n_turn = max(2, int(math.ceil(abs(turn) / (45 * D))))
    c = _centre_for(g, gait.feet[0], 0, heading)
    first = 0 if turn > 0 else 1  # turning left: the left foot opens first
    for k in range(n_turn):
        h = heading + turn * (k + 1) / n_turn
        feet = _stand_feet(g, c, h)
        for sd in ((first, 1 - first) if k == n_turn - 1 else (first,) if k % 2 == 0 else (1 - first,)):
            gait.add(sd, ctx.u(0.45, 0.65) / max(ctx.speed, 0.5) ** 0.5, feet[sd], h, "flat", lift=ctx.u(0.025, 0.04),
                     overlap=ctx.u(0.1, 0.2))
    last = heading + turn
    feet = _stand_feet(g, c, last)
    for sd in range(2):
        if abs(gait.yaw[sd] - last) > 1e-6 or np.linalg.norm(gait.feet[sd] - feet[sd]) > 1e-6:
            gait.add(sd, ctx.u(0.45, 0.6), feet[sd], last, "flat", lift=0.03, overlap=ctx.u(0.1, 0.2))
    arrays, contact = gait.render(settle=ctx.u(0.6, 1.0))
    tr.dense(arrays, contact)


def _centre_for(geom: BodyGeometry, foot: np.ndarray, side: int, yaw: float) -> np.ndarray:
    """Standing centre that puts foot ``side`` of the T-pose arrangement at ``foot``."""
    rest = geom.standing_feet()
    mid = rest.mean(axis=0)
    c = foot - _rot_y(yaw) @ (rest[side] - mid)
    c[1] = 0.0
    return c


def side_steps(ctx: ActionContext, tr: Track, neutral: State, cross: bool = False) -> None:
    """Side steps to one side and back: step-together, or crossing the trailing leg over in front
    of / behind the leading one (grapevine)."""
    g = ctx.geom
    st = tr.state
    heading = float(st.foot_yaw.mean())
    left = np.array([math.cos(heading), 0.0, -math.sin(heading)])
    fwd = np.array([math.sin(heading), 0.0, math.cos(heading)])
    gait = Gait(ctx, st)
    t_step = ctx.u(0.5, 0.75) / max(ctx.speed, 0.5) ** 0.5
    _gait_style(ctx, gait, 0.3, 0.6)
    gait.configure(step_len=1.0, drop=ctx.u(0.01, 0.03), pelvis_rot=0.0, obliquity=ctx.u(2, 4) * D,
                   lean=ctx.u(0, 3) * D, arm_swing=0.0, elbow=0.0, elbow_base=ctx.u(5, 15) * D,
                   arm_bias=ctx.u(0, 8) * D)
    direction = ctx.choice([1.0, -1.0])
    rest_w = float(np.linalg.norm(g.standing_feet()[0] - g.standing_feet()[1]))
    n_cycles = int(ctx.rng.integers(2, 5))
    for leg in range(2):
        lead = 0 if direction > 0 else 1  # moving left: the left foot leads
        trail = 1 - lead
        for k in range(n_cycles):
            if not cross:
                out = gait.feet[lead] + left * direction * ctx.u(0.25, 0.4)
                gait.add(lead, t_step, out, heading, "flat", lift=ctx.u(0.03, 0.05), overlap=ctx.u(0.12, 0.25))
                close = gait.feet[lead] - left * direction * rest_w * ctx.u(0.6, 0.9)
                gait.add(trail, t_step, close, heading, "flat", lift=ctx.u(0.03, 0.05), overlap=ctx.u(0.12, 0.25))
            else:
                out = gait.feet[lead] + left * direction * ctx.u(0.2, 0.3)
                gait.add(lead, t_step, out, heading, "flat", lift=ctx.u(0.03, 0.05), overlap=ctx.u(0.12, 0.25))
                front = k % 2 == 0
                over = gait.feet[lead] + left * direction * ctx.u(0.04, 0.08) + fwd * (1 if front else -1) * ctx.u(0.06, 0.1)
                gait.add(trail, t_step * 1.2, over, heading - direction * ctx.u(0, 8) * D,
                         "cross_front" if front else "cross_back", lift=ctx.u(0.04, 0.06), overlap=ctx.u(0.15, 0.25))
                out = gait.feet[trail] + left * direction * ctx.u(0.2, 0.3)
                gait.add(lead, t_step * 1.2, out, heading, "cross_back" if front else "cross_front",
                         lift=ctx.u(0.04, 0.06), overlap=ctx.u(0.15, 0.25))
                close = gait.feet[lead] - left * direction * rest_w * ctx.u(0.6, 0.9)
                gait.add(trail, t_step, close, heading, "flat", lift=ctx.u(0.03, 0.05), overlap=ctx.u(0.12, 0.25))
        direction = -direction
    # back to the standing arrangement
    c = 0.5 * (_centre_for(g, gait.feet[0], 0, heading) + _centre_for(g, gait.feet[1], 1, heading))
    feet = _stand_feet(g, c, heading)
    for sd in range(2):
        if np.linalg.norm(gait.feet[sd] - feet[sd]) > 1e-6:
            gait.add(sd, t_step, feet[sd], heading, "flat", lift=0.03, overlap=ctx.u(0.12, 0.25))
    arrays, contact = gait.render(settle=ctx.u(0.6, 1.0))
    tr.dense(arrays, contact)


def cross_steps(ctx: ActionContext, tr: Track, neutral: State) -> None:
    side_steps(ctx, tr, neutral, cross=True)


WALK_MENU = [(1.6, walk_across), (0.7, side_steps), (0.7, cross_steps)]


def plan_walking(ctx: ActionContext) -> MotionPlan:
    """Walking: across the capture area on a gently curving path (cadence 95-120 steps/min, step
    0.55-0.75 m scaled by leg length, heel-toe roll), stopping and turning round; side steps to
    one side and back with and without crossing the legs over. Stance feet never slide."""
    track, neutral = begin(ctx)
    fill(ctx, track, WALK_MENU, neutral, min_left_s=3.0)
    finish(ctx, track)
    return track.build({"action": "walking"})
