"""Actions with leg work: ``lower_body``, ``lunges``, ``jumping_jacks`` and ``sitting``.

The planners work at heading 0 (forward = +z, the subject's left = +x; the generator turns the
clip afterwards). Planted feet are leg-IK targets, so they cannot slide; raised legs are the
standing IK solution plus channel offsets (``plan`` module doc). Pelvis positions of squats,
lunges and sitting come from a sagittal-plane two-segment leg model with the subject's thigh and
shin lengths (``_hip_over_ankle``), so the IK solutions land near the intended joint angles.
Angles in radians (``D`` converts degrees), lengths in metres.
"""
from __future__ import annotations

import math

import numpy as np

from empose_core.data.motion.actions_upper import _arms_like, fill, go, pause, try_add
from empose_core.data.motion.plan import MotionPlan, State, Track
from empose_core.data.motion.skeleton import ANKLE, HIP, BodyGeometry, foot_rotation_np, max_pelvis_height
from empose_core.data.motion.stance import (ANKLES, D, ELBOWS, HIPS, KNEES, SPINE, SPINE_SPLIT, TOES, WRISTS,
                                            ActionContext,
                                            begin, finish, head, state_distance, trunk)

CAP_LEGS = 4.0  # rad/s peak for the deliberate leg exercises
CAP_SIT = 2.5
G = 9.81


# ------------------------------------------------------------------------------------- geometry
def _rx(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def _ankle_from_f(geom: BodyGeometry, side: int, f: np.ndarray, pitch: float = 0.0) -> np.ndarray:
    return f + _rx(pitch) @ (geom.joints[ANKLE[side]] - geom.foot_ref_rest[side])


def _f_from_toe(geom: BodyGeometry, side: int, toe: np.ndarray, pitch: float) -> np.ndarray:
    """Foot reference point of a foot pitched (heel up) by ``pitch`` about its toe joint ``toe``."""
    return toe + _rx(pitch) @ (geom.foot_ref_rest[side] - geom.toe_rest[side])


def _toe_of(geom: BodyGeometry, side: int, f: np.ndarray, pitch: float = 0.0) -> np.ndarray:
    return f + _rx(pitch) @ (geom.toe_rest[side] - geom.foot_ref_rest[side])


def _hip_over_ankle(geom: BodyGeometry, ankle_zy: tuple[float, float], shin_tilt: float, knee: float) -> np.ndarray:
    """Sagittal (z, y) hip position for a shin tilted forward by ``shin_tilt`` and a knee flexion."""
    lt, ls = float(geom.thigh.mean()), float(geom.shin.mean())
    kz = ankle_zy[0] + ls * math.sin(shin_tilt)
    ky = ankle_zy[1] + ls * math.cos(shin_tilt)
    th = knee - shin_tilt  # thigh angle forward of the vertical
    return np.array([kz - lt * math.sin(th), ky + lt * math.cos(th)])


def _pelvis_from_hips(geom: BodyGeometry, hip_zy: np.ndarray, x: float, pitch: float) -> np.ndarray:
    """Pelvis joint position whose (mean) hip joint is at ``hip_zy`` for a root pitched forward."""
    off = _rx(pitch) @ geom.hip_offset.mean(axis=0)
    return np.array([x, hip_zy[1] - off[1], hip_zy[0] - off[2]])


def leg_channels(geom: BodyGeometry, state: State) -> np.ndarray:
    """Channels ``(2, 3, 3)`` (rad) = (left, right) x (hip, knee, ankle) x 3 that the leg IK gives for
    the feet of ``state`` (before the plan's channel offsets and before clamping)."""
    import torch

    from empose_core.data.motion.channels import decompose_channels
    from empose_core.data.motion.skeleton import solve_leg_ik
    from empose_core.rotations import euler_to_matrix, rotation_about_axis

    dt = torch.float64
    root = euler_to_matrix(torch.as_tensor(state.root, dtype=dt)[None], "YXZ")
    pel = torch.as_tensor(state.pelvis, dtype=dt)[None]
    legs = torch.eye(3, dtype=dt).repeat(1, 21, 1, 1)
    for side in range(2):
        fr = torch.as_tensor(foot_rotation_np(state.foot_yaw[side], state.foot_pitch[side]), dtype=dt)[None]
        hip, knee, ankle = solve_leg_ik(geom, side, root, pel, torch.as_tensor(state.foot_pos[side], dtype=dt)[None], fr)
        legs[:, HIPS[side]] = hip
        legs[:, KNEES[side]] = rotation_about_axis("x", knee)
        legs[:, ANKLES[side]] = ankle
    ch = decompose_channels(legs)[0].numpy()
    return np.stack([ch[[HIPS[s], KNEES[s], ANKLES[s]]] for s in range(2)])


def legs_ok(geom: BodyGeometry, state: State, margin: float = 3 * D) -> bool:
    """True if both legs' IK solutions are inside the joint limits with ``margin`` to spare."""
    from empose_core.data.motion.limits import CHANNEL_LOWER, CHANNEL_UPPER
    ch = leg_channels(geom, state)
    for side in range(2):
        rows = [HIPS[side], KNEES[side], ANKLES[side]]
        lo, hi = CHANNEL_LOWER[rows] + margin, CHANNEL_UPPER[rows] - margin
        c = ch[side].copy()
        c[1, 0] = max(c[1, 0], lo[1, 0])  # a straight knee is fine
        if (c < lo).any() or (c > hi).any():
            return False
    return True


def _contact_without(side: int) -> tuple[bool, bool]:
    return (side != 0, side != 1)


def _lift(side: int, h: float) -> tuple[float, float]:
    return (h, 0.0) if side == 0 else (0.0, h)


def _over_foot(state: State, side: int, frac: float) -> np.ndarray:
    """Pelvis x/z moved ``frac`` of the way from the feet's centre to the foot ``side``."""
    centre = state.foot_pos.mean(axis=0)
    p = state.pelvis.copy()
    target = centre + (state.foot_pos[side] - centre) * frac
    p[0], p[2] = target[0], target[2] + (state.pelvis[2] - centre[2])
    return p


def _centred(geom: BodyGeometry, state: State, frac_z: float = 1.0, knee: float = 6 * D) -> np.ndarray:
    """Pelvis between the feet (x), ``frac_z`` of the way to between them in z, as high as the legs
    reach with the knees bent ``knee`` rad."""
    p = state.pelvis.copy()
    centre = state.foot_pos.mean(axis=0)
    rest_dz = geom.standing_pelvis()[2] - geom.standing_feet()[:, 2].mean()
    p[0] = centre[0]
    p[2] = p[2] + frac_z * (centre[2] + rest_dz - p[2])
    probe = state.copy()
    probe.pelvis = p
    p[1] = min(geom.pelvis_height, max_pelvis_height(geom, probe, knee))
    return p


def _hip_extension_line(geom: BodyGeometry, state: State, side: int) -> float:
    """Backward angle (rad) of the hip-to-ankle line of leg ``side`` from the vertical, relative to the
    pelvis pitch: an upper bound of the hip extension the leg IK will need (the knee points forward)."""
    yaw, pitch = state.root[0], state.root[1]
    fwd = np.array([math.sin(yaw), 0.0, math.cos(yaw)])
    hip = state.pelvis + _rx(pitch) @ (geom.joints[HIP[side]] - geom.joints[0])
    ankle = _ankle_from_f(geom, side, state.foot_pos[side], state.foot_pitch[side])
    d = ankle - hip
    return math.atan2(-float(d @ fwd), -d[1]) + pitch


def step_foot(ctx: ActionContext, tr: Track, side: int, f_target: np.ndarray, seconds: float,
              lift: float = 0.06, pitch_target: float = 0.0, shift: float = 0.6,
              stance_pitch: float | None = None, landing_pelvis: np.ndarray | None = None,
              recentre: bool = True) -> None:
    """Shift the weight over the other foot, step ``side`` to ``f_target`` (swing with a ``lift`` bump,
    landing with the heel up by ``pitch_target``; the pelvis moves most of the way towards the new
    stance meanwhile and drops to what the legs will reach at landing), then centre the pelvis
    between the feet. ``stance_pitch``: the stance foot rolls onto its toes (heel up by that angle,
    pivoting about the toe joint) or back onto its heel (0) during the swing. ``landing_pelvis``:
    where the pelvis is at landing (default: nearly centred, as high as the legs reach);
    ``recentre``: end with the pelvis centred between the feet."""
    g = ctx.geom
    stance = 1 - side
    t = tr.state.copy()
    t.root[2] = (1 if stance == 0 else -1) * ctx.u(1, 3) * D
    for frac in (shift, 0.6 * shift, 0.3 * shift, 0.0):  # a far-away foot limits the weight shift
        t.pelvis = _over_foot(tr.state, stance, frac)
        h = max_pelvis_height(g, t, ctx.knee_soft)
        if h > 0.85 * g.pelvis_height and _hip_extension_line(g, t, side) < 20 * D:
            probe = t.copy()
            probe.pelvis[1] = min(tr.state.pelvis[1], h)
            if legs_ok(g, probe, 2 * D):
                break
    t.pelvis[1] = min(tr.state.pelvis[1], h)
    tr.move(ctx.frames(ctx.u(0.5, 0.8)), t)
    t = tr.state.copy()
    t.foot_pos[side] = f_target
    t.foot_pitch[side] = pitch_target
    t.ch[TOES[side], 0] = pitch_target
    if stance_pitch is not None:
        toe = _toe_of(g, stance, tr.state.foot_pos[stance], tr.state.foot_pitch[stance])
        t.foot_pos[stance] = _f_from_toe(g, stance, toe, stance_pitch)
        t.foot_pitch[stance] = stance_pitch
        t.ch[TOES[stance], 0] = stance_pitch
    if landing_pelvis is None:
        landing = _centred(g, t, 0.8)
        x0 = t.pelvis[0]
        for frac in (0.4, 0.6, 0.8, 1.0):  # far sideways steps need the pelvis to follow sooner
            t.pelvis[0] = x0 + frac * (landing[0] - x0)
            t.pelvis[2] = landing[2]
            t.pelvis[1] = min(tr.state.pelvis[1], max_pelvis_height(g, t) - 0.005)
            if legs_ok(g, t, 2 * D):
                break
    else:
        t.pelvis = np.asarray(landing_pelvis, dtype=np.float64).copy()
        t.root[2] = 0.0
    tr.move(ctx.frames(seconds), t, contact=_contact_without(side), lift=_lift(side, lift))
    if recentre:
        t = tr.state.copy()
        t.pelvis = _centred(g, t, 1.0)
        t.root[2] = 0.0
        tr.move(ctx.frames(ctx.u(0.5, 0.8)), t)


# ---------------------------------------------------------------------------------- leg raises
def _raise(ctx: ActionContext, tr: Track, side: int, offsets: dict, seconds: float, hold: float,
           reps: int = 1, cap: float = CAP_LEGS, clear_s: float = 0.4) -> None:
    """Weight over the other foot; add channel offsets to the raised leg (reps times); back.
    ``cap``: peak angular speed (rad/s) of the moves; ``clear_s``: time to lift the foot off."""
    stance = 1 - side
    base = tr.state.copy()
    t = base.copy()
    t.pelvis = _over_foot(base, stance, ctx.u(0.6, 0.8))
    t.root[2] = (1 if stance == 0 else -1) * ctx.u(2, 4) * D
    t.pelvis[1] = min(t.pelvis[1], max_pelvis_height(ctx.geom, t, ctx.knee_soft))
    t.arms[:, 0] = ctx.u(10, 35) * D  # arms out a little for balance
    go(ctx, tr, t, ctx.u(0.8, 1.2), cap)
    shifted = tr.state.copy()
    contact = _contact_without(side)
    clear = _cleared(ctx.geom, shifted, side)
    for _ in range(reps):
        up = shifted.copy()
        for (row, col), v in offsets.items():
            up.ch[row[side] if isinstance(row, tuple) else row, col] = v
        tr.move(ctx.move_frames(clear_s, state_distance(tr.state, clear), cap), clear, contact=contact)
        tr.move(ctx.move_frames(seconds, state_distance(clear, up), cap), up, contact=contact)
        tr.hold(ctx.frames(hold), contact=contact)
        tr.move(ctx.move_frames(seconds, state_distance(up, clear), cap), clear, contact=contact)
        tr.move(ctx.move_frames(clear_s, state_distance(clear, shifted), cap), shifted, contact=contact)
    back = base.copy()
    back.arms = tr.state.arms.copy()
    go(ctx, tr, back, ctx.u(0.8, 1.2), cap)
    go(ctx, tr, _arms_like(tr.state, base), 0.5, cap)


def _cleared(geom: BodyGeometry, shifted: State, side: int, height: float = 0.04) -> State:
    """The free foot lifted ``height`` m and moved under its hip (so the leg IK's solution is a
    plain hanging leg with a bent knee, with no ab/adduction or ankle tilt that raise offsets would
    turn into a toe or edge dipping into the ground)."""
    c = shifted.copy()
    hip = shifted.pelvis + _rx(shifted.root[1]) @ geom.hip_offset[side]
    f = shifted.foot_pos[side].copy()
    f[0] = hip[0] + (geom.foot_ref_rest[side, 0] - geom.joints[ANKLE[side], 0])
    f[1] = height
    c.foot_pos[side] = f
    c.foot_pitch[side] = 0.0
    return c


def lb_front_raise(ctx, tr, neutral):
    side = int(ctx.rng.integers(2))
    off = {(HIPS, 0): ctx.amplitude * ctx.u(40, 70) * D, (KNEES, 0): ctx.u(0, 25) * D, (ANKLES, 0): -ctx.u(0, 20) * D}
    _raise(ctx, tr, side, off, ctx.u(1.0, 1.8), ctx.u(0.2, 1.0), reps=int(ctx.rng.integers(1, 3)))


def lb_side_raise(ctx, tr, neutral):
    side = int(ctx.rng.integers(2))
    off = {(HIPS, 1): ctx.amplitude * ctx.u(25, 35) * D, (KNEES, 0): ctx.u(3, 12) * D}
    _raise(ctx, tr, side, off, ctx.u(1.0, 1.8), ctx.u(0.2, 0.8), reps=int(ctx.rng.integers(1, 3)))


def lb_swing(ctx, tr, neutral):
    """Leg swings forward and back (hip flexion/extension), knee slightly bent."""
    side = int(ctx.rng.integers(2))
    stance = 1 - side
    base = tr.state.copy()
    t = base.copy()
    t.pelvis = _over_foot(base, stance, ctx.u(0.6, 0.8))
    t.pelvis[1] = min(t.pelvis[1], max_pelvis_height(ctx.geom, t, ctx.knee_soft))
    t.arms[:, 0] = ctx.u(15, 40) * D
    go(ctx, tr, t, ctx.u(0.8, 1.2), CAP_LEGS)
    shifted = tr.state.copy()
    contact = _contact_without(side)
    fwd, bwd = ctx.amplitude * ctx.u(40, 65) * D, ctx.u(15, 25) * D
    lift = _cleared(ctx.geom, shifted, side, 0.06)  # the free leg is as long as the stance leg
    tr.move(ctx.move_frames(0.6, state_distance(shifted, lift), CAP_LEGS), lift, contact=contact)
    states, durs = [], []
    prev = lift
    for k in range(int(ctx.rng.integers(2, 5))):
        for v, knee in ((fwd, ctx.u(5, 20) * D), (-bwd, ctx.u(15, 30) * D)):
            mid = lift.copy()  # passing under the hip with the knee bent (foot clearance)
            mid.ch[HIPS[side], 0] = 0.5 * (v + prev.ch[HIPS[side], 0])
            mid.ch[KNEES[side], 0] = ctx.u(15, 25) * D
            s = lift.copy()
            s.ch[HIPS[side], 0] = v
            s.ch[KNEES[side], 0] = knee
            s.ch[ANKLES[side], 0] = -ctx.u(5, 15) * D
            half = ctx.move_frames(ctx.u(0.35, 0.55), state_distance(prev, s), CAP_LEGS * 0.5)
            states += [mid, s]
            durs += [half, half]
            prev = s
    states.append(lift)
    durs.append(ctx.move_frames(0.8, state_distance(prev, lift), CAP_LEGS))
    tr.keys(durs, states, contact=contact)
    tr.move(ctx.move_frames(0.6, state_distance(lift, shifted), CAP_LEGS), shifted, contact=contact)
    go(ctx, tr, base, ctx.u(0.8, 1.2), CAP_LEGS)


def lb_rotate_out(ctx, tr, neutral):
    """Raise the knee (hip and knee flexed), rotate the thigh outwards and back, put the leg down."""
    side = int(ctx.rng.integers(2))
    stance = 1 - side
    base = tr.state.copy()
    t = base.copy()
    t.pelvis = _over_foot(base, stance, ctx.u(0.65, 0.8))
    t.pelvis[1] = min(t.pelvis[1], max_pelvis_height(ctx.geom, t, ctx.knee_soft))
    t.arms[:, 0] = ctx.u(15, 35) * D
    go(ctx, tr, t, ctx.u(0.8, 1.2), CAP_LEGS)
    shifted = tr.state.copy()
    contact = _contact_without(side)
    clear = _cleared(ctx.geom, shifted, side)
    up = shifted.copy()
    up.ch[HIPS[side], 0] = ctx.amplitude * ctx.u(60, 85) * D
    up.ch[KNEES[side], 0] = ctx.u(70, 95) * D
    tr.move(ctx.move_frames(0.4, state_distance(shifted, clear), CAP_LEGS), clear, contact=contact)
    tr.move(ctx.move_frames(ctx.u(1.0, 1.6), state_distance(clear, up), CAP_LEGS), up, contact=contact)
    rot = up.copy()
    rot.ch[HIPS[side], 1] = ctx.u(10, 25) * D
    rot.ch[HIPS[side], 2] = -ctx.amplitude * ctx.u(30, 45) * D  # external rotation
    tr.move(ctx.move_frames(ctx.u(1.0, 1.6), state_distance(up, rot), CAP_LEGS), rot, contact=contact)
    tr.hold(ctx.frames(ctx.u(0.2, 0.8)), contact=contact)
    tr.move(ctx.move_frames(ctx.u(1.0, 1.6), state_distance(rot, up), CAP_LEGS), up, contact=contact)
    tr.move(ctx.move_frames(ctx.u(1.0, 1.6), state_distance(up, clear), CAP_LEGS), clear, contact=contact)
    tr.move(ctx.move_frames(0.4, state_distance(clear, shifted), CAP_LEGS), shifted, contact=contact)
    go(ctx, tr, base, ctx.u(0.8, 1.2), CAP_LEGS)


def lb_heel_to_buttock(ctx, tr, neutral):
    side = int(ctx.rng.integers(2))
    off = {(HIPS, 0): -ctx.u(0, 5) * D, (KNEES, 0): ctx.amplitude * ctx.u(115, 130) * D,
           (ANKLES, 0): -ctx.u(0, 15) * D}
    _raise(ctx, tr, side, off, ctx.u(1.0, 1.6), ctx.u(0.3, 1.0), reps=int(ctx.rng.integers(1, 3)))


# ------------------------------------------------------------------------------ squats and co.
def _squat_state(ctx: ActionContext, base: State, knee: float, shin_tilt: float, pitch: float,
                 spine: float, heel_pitch: float = 0.0) -> State:
    g = ctx.geom
    s = base.copy()
    hips = []
    for side in range(2):
        f = base.foot_pos[side]
        if heel_pitch > 0:
            toe = _toe_of(g, side, f)
            s.foot_pos[side] = _f_from_toe(g, side, toe, heel_pitch)
            s.foot_pitch[side] = heel_pitch
            s.ch[TOES[side], 0] = heel_pitch
        ankle = _ankle_from_f(g, side, s.foot_pos[side], heel_pitch)
        hips.append(_hip_over_ankle(g, (ankle[2], ankle[1]), shin_tilt, knee))
    hip = np.mean(hips, axis=0)
    s.pelvis = _pelvis_from_hips(g, hip, base.pelvis[0], pitch)
    s.root[1] = pitch
    trunk(s, flexion=spine)
    head(s, flexion=-0.5 * spine)
    return s


def lb_squats(ctx, tr, neutral):
    """Squats: hips 80-100 deg, knees 100-120 deg, ankles 20-30 deg, trunk forward; arms forward."""
    a = ctx.amplitude
    base = tr.state.copy()
    reps = int(ctx.rng.integers(2, 6))
    arms_fwd = ctx.rng.random() < 0.7
    for _ in range(reps):
        knee = (70 + a * ctx.u(35, 50)) * D
        s = _squat_state(ctx, base, knee, ctx.u(18, 27) * D, ctx.u(10, 22) * D, ctx.u(5, 15) * D)
        if arms_fwd:
            s.arms[:, 0] = ctx.u(70, 95) * D
            s.arms[:, 1] = 0.0
            s.ch[list(ELBOWS), 0] = ctx.u(0, 20) * D
        go(ctx, tr, s, ctx.u(1.2, 2.0), CAP_LEGS)
        pause(ctx, tr, 0.1, 0.5)
        up = base.copy()
        if arms_fwd:
            up.arms = s.arms.copy()
            up.arms[:, 0] = ctx.u(30, 60) * D
        go(ctx, tr, up, ctx.u(1.2, 2.0), CAP_LEGS)
    go(ctx, tr, base, ctx.u(0.8, 1.2), CAP_LEGS)


def lb_crouch(ctx, tr, neutral):
    """Crouching: deep squat on the balls of the feet (heels up), arms forward, hold, stand up."""
    base = tr.state.copy()
    s = _squat_state(ctx, base, ctx.u(125, 135) * D, ctx.u(38, 45) * D, ctx.u(10, 22) * D, ctx.u(15, 30) * D,
                     heel_pitch=ctx.u(18, 25) * D)
    s.arms[:, 0] = ctx.u(40, 70) * D
    s.arms[:, 1] = 0.0
    s.ch[list(ELBOWS), 0] = ctx.u(20, 60) * D
    go(ctx, tr, s, ctx.u(1.8, 2.6), CAP_LEGS)
    pause(ctx, tr, 0.8, 2.5)
    go(ctx, tr, base, ctx.u(1.8, 2.6), CAP_LEGS)


def lb_calf_raises(ctx, tr, neutral):
    g = ctx.geom
    base = tr.state.copy()
    for _ in range(int(ctx.rng.integers(2, 5))):
        s = base.copy()
        p = ctx.u(15, 25) * D
        for side in range(2):
            s.foot_pos[side] = _f_from_toe(g, side, _toe_of(g, side, base.foot_pos[side]), p)
            s.foot_pitch[side] = p
            s.ch[TOES[side], 0] = p
        rise = _ankle_from_f(g, 0, s.foot_pos[0], p)[1] - _ankle_from_f(g, 0, base.foot_pos[0])[1]
        s.pelvis[1] = base.pelvis[1] + rise
        go(ctx, tr, s, ctx.u(0.8, 1.3), CAP_LEGS)
        pause(ctx, tr, 0.1, 0.6)
        go(ctx, tr, base, ctx.u(0.8, 1.3), CAP_LEGS)


LOWER_MENU = [(1.0, lb_front_raise), (0.8, lb_side_raise), (0.7, lb_swing), (0.7, lb_rotate_out),
              (0.6, lb_heel_to_buttock), (1.0, lb_squats), (0.6, lb_crouch), (0.4, lb_calf_raises)]


def plan_lower_body(ctx: ActionContext) -> MotionPlan:
    """Lower body: leg raises left and right (front, side, leg swings, raise then rotate outwards,
    heel to buttock) standing on the other leg, squats, crouching and calf raises."""
    track, neutral = begin(ctx)
    fill(ctx, track, LOWER_MENU, neutral)
    finish(ctx, track)
    return track.build({"action": "lower_body"})


# ------------------------------------------------------------------------------------- lunges
def _lunge_shape(geom: BodyGeometry, shin_tilt: float, knee: float, rear_ext: float):
    """Sagittal lunge, relative to the front ankle at z = 0.

    The rear foot stands on its toes with the heel up by ``pitch``; its ankle can dorsiflex at most
    ~27 deg (limit 30) and its toes extend at most 45 deg, so the front knee is reduced from ``knee``
    (in 3 deg steps, down to 50 deg) until the rear leg fits. Returns (hip (z, y), rear toe joint z,
    rear heel pitch, front knee used).
    """
    lt, ls = float(geom.thigh.mean()), float(geom.shin.mean())
    ha = float(geom.ankle_height.mean())
    v = geom.joints[ANKLE[0]] - geom.toe_rest[0]
    toe_h = float(geom.toe_height.mean())
    k = knee
    while True:
        hip = _hip_over_ankle(geom, (0.0, ha), shin_tilt, k)
        pitch, theta = 30 * D, 0.0
        for _ in range(8):  # fixed point: heel pitch <-> rear shin angle
            c, s = math.cos(pitch), math.sin(pitch)
            vy, vz = c * v[1] - s * v[2], s * v[1] + c * v[2]
            arg = (hip[1] - lt * math.cos(rear_ext) - toe_h - vy) / ls
            theta = max(math.acos(max(-1.0, min(1.0, arg))), rear_ext)
            pitch = min(45 * D, max(10 * D, theta - 25 * D))
        if theta - pitch <= 27 * D or k <= 50 * D:
            break
        k -= 3 * D
    c, s = math.cos(pitch), math.sin(pitch)
    vz = s * v[1] + c * v[2]
    ankle_z = hip[0] - lt * math.sin(rear_ext) - ls * math.sin(theta)
    return hip, ankle_z - vz, pitch, k


def _lunge(ctx: ActionContext, tr: Track, front: int, backward: bool) -> None:
    """One forward (the front foot steps out) or backward (the rear foot steps back) lunge: step,
    go down, hold, come up part-way, step back to the standing stance."""
    g = ctx.geom
    a = ctx.amplitude
    rear = 1 - front
    base = tr.state.copy()
    knee = (70 + 20 * a) * D + ctx.u(0, 12) * D
    pitch_trunk = -ctx.u(0, 8) * D  # slight posterior tilt: keeps the rear hip inside its extension range
    hip, rear_toe_z, pitch_r, _ = _lunge_shape(g, ctx.u(0, 10) * D, knee, ctx.u(8, 16) * D)
    ha = _ankle_from_f(g, front, base.foot_pos[front])
    x_front = base.foot_pos[front, 0] + (g.joints[0, 0] - base.foot_pos[front, 0]) * ctx.u(0.0, 0.3)
    if backward:
        z0 = ha[2]
        rear_toe = _toe_of(g, rear, base.foot_pos[rear])
        rear_toe[2] = z0 + rear_toe_z
        rear_f_down = _f_from_toe(g, rear, rear_toe, pitch_r)
        front_f = base.foot_pos[front].copy()
    else:
        toe_now = _toe_of(g, rear, base.foot_pos[rear])
        z0 = toe_now[2] - rear_toe_z
        front_f = base.foot_pos[front].copy()
        front_f[0] = x_front
        front_f[2] += z0 - ha[2]
        rear_f_down = _f_from_toe(g, rear, toe_now, pitch_r)
    bottom = base.copy()
    bottom.foot_pos[front] = front_f
    bottom.foot_pos[rear] = rear_f_down
    bottom.foot_pitch[rear] = pitch_r
    bottom.ch[TOES[rear], 0] = pitch_r
    bottom.pelvis = _pelvis_from_hips(g, np.array([z0 + hip[0], hip[1]]),
                                      0.5 * (front_f[0] + rear_f_down[0]), pitch_trunk)
    bottom.root[1] = pitch_trunk
    bottom.arms[:, 0] = ctx.u(5, 25) * D
    if ctx.rng.random() < 0.4:  # hands on the hips
        bottom.arms[:, 0] = ctx.u(25, 35) * D
        bottom.arms[:, 1] = ctx.u(70, 90) * D
        bottom.ch[list(ELBOWS), 0] = ctx.u(80, 100) * D
    mid = bottom.copy()
    for frac in np.linspace(ctx.u(0.35, 0.5), 0.0, 6):  # part-way up, while the rear hip can follow
        mid.pelvis = bottom.pelvis + (base.pelvis - bottom.pelvis) * frac
        mid.pelvis[2] = bottom.pelvis[2]
        mid.pelvis[1] = min(mid.pelvis[1], max_pelvis_height(g, mid) - 0.01)
        if legs_ok(g, mid):
            break
    # 1) step out, landing part-way down
    if backward:
        step_foot(ctx, tr, rear, rear_f_down, ctx.u(0.8, 1.2), lift=ctx.u(0.04, 0.07), shift=0.7,
                  pitch_target=pitch_r, landing_pelvis=mid.pelvis, recentre=False)
    else:
        step_foot(ctx, tr, front, front_f, ctx.u(0.8, 1.2), lift=ctx.u(0.05, 0.08), shift=0.7,
                  stance_pitch=pitch_r, landing_pelvis=mid.pelvis, recentre=False)
    # 2) down, hold, up part-way
    go(ctx, tr, bottom, ctx.u(0.8, 1.3), CAP_LEGS)
    pause(ctx, tr, 0.3, 0.8)
    go(ctx, tr, mid, ctx.u(0.8, 1.3), CAP_LEGS)
    # 3) step back to the standing stance
    home = base.copy()
    home.arms = mid.arms.copy()
    home.ch[list(ELBOWS)] = mid.ch[list(ELBOWS)]
    if backward:
        step_foot(ctx, tr, rear, base.foot_pos[rear], ctx.u(0.8, 1.2), lift=ctx.u(0.04, 0.07), shift=0.5,
                  landing_pelvis=home.pelvis)
    else:
        step_foot(ctx, tr, front, base.foot_pos[front], ctx.u(0.8, 1.2), lift=ctx.u(0.05, 0.08), shift=0.7,
                  stance_pitch=0.0, landing_pelvis=home.pelvis)
    go(ctx, tr, base, ctx.u(0.6, 1.0), CAP_LEGS)


def _side_lunge(ctx: ActionContext, tr: Track, lead: int) -> None:
    g = ctx.geom
    other = 1 - lead
    base = tr.state.copy()
    sgn = 1.0 if lead == 0 else -1.0
    target = base.foot_pos[lead].copy()
    target[0] += sgn * g.leg_length * ctx.u(0.35, 0.5)
    step_foot(ctx, tr, lead, target, ctx.u(0.8, 1.2), lift=ctx.u(0.04, 0.07), shift=0.7)
    wide = tr.state.copy()
    wide.pelvis[1] = min(wide.pelvis[1], max_pelvis_height(g, wide))
    down = wide.copy()
    drop = g.leg_length * ctx.u(0.2, 0.3) * ctx.amplitude
    down.pelvis[1] = wide.pelvis[1] - drop
    lat = wide.foot_pos[lead, 0] - wide.foot_pos[other, 0]
    down.pelvis[0] = wide.pelvis[0] + 0.5 * lat * ctx.u(0.35, 0.55)
    down.pelvis[2] -= ctx.u(0.05, 0.12)
    down.root[1] = ctx.u(10, 25) * D
    trunk(down, flexion=ctx.u(5, 15) * D)
    down.arms[:, 0] = ctx.u(40, 80) * D
    down.arms[:, 1] = 0.0
    down.pelvis[1] = min(down.pelvis[1], max_pelvis_height(g, down) - 0.02)
    go(ctx, tr, down, ctx.u(1.0, 1.6), CAP_LEGS)
    pause(ctx, tr, 0.3, 0.8)
    go(ctx, tr, wide, ctx.u(1.0, 1.6), CAP_LEGS)
    step_foot(ctx, tr, lead, base.foot_pos[lead], ctx.u(0.8, 1.2), lift=ctx.u(0.04, 0.07), shift=0.7)
    go(ctx, tr, base, ctx.u(0.6, 1.0), CAP_LEGS)


def lu_forward(ctx, tr, neutral):
    side = int(ctx.rng.integers(2))
    for k in range(int(ctx.rng.integers(1, 3))):
        _lunge(ctx, tr, side, backward=False)
        side = 1 - side


def lu_backward(ctx, tr, neutral):
    side = int(ctx.rng.integers(2))
    for k in range(int(ctx.rng.integers(1, 3))):
        _lunge(ctx, tr, side, backward=True)
        side = 1 - side


def lu_side(ctx, tr, neutral):
    side = int(ctx.rng.integers(2))
    for k in range(int(ctx.rng.integers(1, 3))):
        _side_lunge(ctx, tr, side)
        side = 1 - side


LUNGE_MENU = [(1.6, lu_forward), (0.8, lu_backward), (0.5, lu_side), (0.4, lb_crouch)]


def plan_lunges(ctx: ActionContext) -> MotionPlan:
    """Lunges: crouching, forward lunges with the left and right foot in front (front hip ~90 deg,
    front knee ~90 deg, rear knee 60-80 deg on the ball of the foot, pelvis 25-40 cm lower), some
    backward and sideways lunges; trunk upright."""
    track, neutral = begin(ctx)
    if ctx.rng.random() < 0.6:
        try_add(ctx, track, lb_crouch, neutral)
    fill(ctx, track, LUNGE_MENU, neutral)
    finish(ctx, track)
    return track.build({"action": "lunges"})


# ------------------------------------------------------------------------------- jumping jacks
def _hermite(y0: float, v0: float, y1: float, v1: float, n: int, dt: float) -> np.ndarray:
    h = n * dt
    u = np.arange(1, n + 1) / n
    u2, u3 = u * u, u * u * u
    return ((2 * u3 - 3 * u2 + 1) * y0 + (u3 - 2 * u2 + u) * h * v0 + (-2 * u3 + 3 * u2) * y1
            + (u3 - u2) * h * v1)


def _jacks(ctx: ActionContext, tr: Track, count: int) -> None:
    """``count`` jumping jacks from and back to the closed stance, as dense frames."""
    g = ctx.geom
    fps = ctx.fps
    dt = 1.0 / fps
    closed = tr.state.copy()
    freq = min(1.25, max(0.7, ctx.u(0.8, 1.1) * ctx.speed))
    period = 1.0 / freq
    t_air = min(2.0 * math.sqrt(2.0 * ctx.u(0.05, 0.15) / G), period / 2.0 - 0.25)  # >= 0.25 s on the ground
    t_ground = period / 2.0 - t_air
    h_jump = G * t_air * t_air / 8.0
    n_air, n_gnd = max(2, int(round(t_air * fps))), max(3, int(round(t_ground * fps)))
    abd = ctx.amplitude * ctx.u(20, 28) * D
    opened = closed.copy()
    for side in range(2):
        sgn = 1.0 if side == 0 else -1.0
        hip_x = g.joints[HIP[side], 0]
        opened.foot_pos[side, 0] = hip_x + sgn * g.leg_length * math.sin(abd) + (g.foot_ref_rest[side, 0] - g.joints[ANKLE[side], 0])
    pitch_air = ctx.u(15, 25) * D
    e_down, e_up = closed.arms[0, 0], ctx.u(160, 172) * D
    opened.arms[:, 0] = e_up
    opened.arms[:, 1] = 90 * D
    opened.ch[list(ELBOWS), 0] = ctx.u(5, 20) * D

    def stance_pose(base: State, pitch: float) -> State:
        s = base.copy()
        for side in range(2):
            toe = _toe_of(g, side, base.foot_pos[side])
            s.foot_pos[side] = _f_from_toe(g, side, toe, pitch)
            s.foot_pitch[side] = pitch
            s.ch[TOES[side], 0] = pitch
        return s

    stances = [closed, opened]
    heights = []
    for st in stances:
        tip = stance_pose(st, pitch_air)
        flat_h = max_pelvis_height(g, st, 10 * D)  # knees never lock: landings stay soft
        tip_h = max_pelvis_height(g, tip, 10 * D)
        heights.append((flat_h, tip_h))
    frames: dict[str, list] = {k: [] for k in ("ch", "arms", "root", "pelvis", "foot_pos", "foot_yaw", "foot_pitch")}
    contacts: list[np.ndarray] = []

    keys: list[tuple[float, float]] = [(0.0, 0.0)]  # (frame, openness) at the middle of each ground phase
    count_frames = [0]

    def emit(state_arrays: dict, contact: bool, openness: float | None = None) -> None:
        n_new = len(state_arrays["pelvis"])
        for k in frames:
            frames[k].append(state_arrays[k])
        contacts.append(np.full((n_new, 2), contact))
        if openness is not None:
            keys.append((count_frames[0] + 0.5 * n_new, openness))
        count_frames[0] += n_new

    v_air = G * t_air / 2.0  # take-off / landing vertical speed
    dip = ctx.u(0.02, 0.045)
    seq = [0, 1] * count + [0]
    # launch from the closed stance: a short countermovement then take-off
    for k in range(len(seq) - 1):
        a, b = stances[seq[k]], stances[seq[k + 1]]
        (fa, ta), (_, tb) = heights[seq[k]], heights[seq[k + 1]]
        # ground phase on stance a: land (from the previous flight) / dip / push off
        first = k == 0
        n = n_gnd if not first else max(n_gnd, int(round(0.5 * fps)))
        half = n // 2
        y_land = ta
        y_low = fa - dip
        if first:
            y_part1 = _hermite(a.pelvis[1], 0.0, y_low, 0.0, half, dt)
        else:
            y_part1 = _hermite(y_land, -v_air, y_low, 0.0, half, dt)
        y_part2 = _hermite(y_low, 0.0, ta, v_air, n - half, dt)
        y = np.concatenate([y_part1, y_part2])
        u = np.arange(1, n + 1) / n
        pitch = np.where(u < 0.3, pitch_air * (1 - np.clip(u / 0.3, 0, 1)) if not first else 0.0, 0.0)
        pitch = np.where(u > 0.65, pitch_air * np.clip((u - 0.65) / 0.35, 0, 1), pitch)
        ga = {kk: np.broadcast_to(getattr(a, kk), (n,) + getattr(a, kk).shape).copy() for kk in frames}
        ga["pelvis"][:, 1] = y
        for side in range(2):
            toe = _toe_of(g, side, a.foot_pos[side])
            for i in range(n):
                ga["foot_pos"][i, side] = _f_from_toe(g, side, toe, pitch[i])
            ga["foot_pitch"][:, side] = pitch
            ga["ch"][:, TOES[side], 0] = pitch
        emit(ga, True, float(seq[k]))
        # flight a -> b
        m = n_air
        u = np.arange(1, m + 1) / m
        s = u * u * u * (10 + u * (-15 + 6 * u))
        fl = {kk: (getattr(a, kk)[None] + (getattr(b, kk) - getattr(a, kk))[None]
                   * s.reshape((-1,) + (1,) * getattr(a, kk).ndim)) for kk in frames}
        yy = ta + (tb - ta) * u + 4.0 * h_jump * u * (1 - u)
        fl["pelvis"][:, 1] = yy
        for side in range(2):
            toe_a = _toe_of(g, side, a.foot_pos[side])
            toe_b = _toe_of(g, side, b.foot_pos[side])
            toe = toe_a[None] + (toe_b - toe_a)[None] * s[:, None]
            toe[:, 1] = toe_a[1] + (yy - (ta + (tb - ta) * u)) * 0.9
            for i in range(m):
                fl["foot_pos"][i, side] = _f_from_toe(g, side, toe[i], pitch_air)
            fl["foot_pitch"][:, side] = pitch_air
            fl["ch"][:, TOES[side], 0] = pitch_air
        emit(fl, False)
    # final landing and recovery on the closed stance
    n = max(n_gnd, int(round(0.5 * fps)))
    fa, ta = heights[0]
    a = stances[0]
    y = np.concatenate([_hermite(ta, -v_air, fa - dip, 0.0, n // 2, dt),
                        _hermite(fa - dip, 0.0, a.pelvis[1], 0.0, n - n // 2, dt)])
    ga = {kk: np.broadcast_to(getattr(a, kk), (n,) + getattr(a, kk).shape).copy() for kk in frames}
    ga["pelvis"][:, 1] = y
    u = np.arange(1, n + 1) / n
    pitch = pitch_air * (1 - np.clip(u / 0.3, 0, 1))
    for side in range(2):
        toe = _toe_of(g, side, a.foot_pos[side])
        for i in range(n):
            ga["foot_pos"][i, side] = _f_from_toe(g, side, toe, pitch[i])
        ga["foot_pitch"][:, side] = pitch
        ga["ch"][:, TOES[side], 0] = pitch
    emit(ga, True, 0.0)
    arrays = {k: np.concatenate(v, axis=0) for k, v in frames.items()}
    # Arms and elbows follow one smooth (cosine) openness curve through the middles of the ground
    # phases, so they move over the whole half-cycle, not only during the short flights.
    total = count_frames[0]
    kf = np.array([k[0] for k in keys] + [float(total)])
    kv = np.array([k[1] for k in keys] + [0.0])
    f = np.arange(1, total + 1, dtype=np.float64)
    idx = np.clip(np.searchsorted(kf, f, side="right") - 1, 0, len(kf) - 2)
    span = np.maximum(kf[idx + 1] - kf[idx], 1e-9)
    tau = np.clip((f - kf[idx]) / span, 0.0, 1.0)
    o = kv[idx] + (kv[idx + 1] - kv[idx]) * 0.5 * (1.0 - np.cos(np.pi * tau))
    arrays["arms"][:, :, 0] = (e_down + (e_up - e_down) * o)[:, None]
    arrays["arms"][:, :, 1] = 90 * D
    for side in range(2):
        row = ELBOWS[side]
        arrays["ch"][:, row, 0] = closed.ch[row, 0] + (opened.ch[row, 0] - closed.ch[row, 0]) * o
    tr.dense(arrays, np.concatenate(contacts, axis=0))


def plan_jumping_jacks(ctx: ActionContext) -> MotionPlan:
    """Jumping jacks: sets of 3-5 at 0.8-1.3 Hz. Each jump is ballistic (5-15 cm, shorter when the
    tempo needs it) with the feet leaving the ground on the balls of the feet; feet together with
    the arms down in the closed phase, feet apart (hips abducted 20-28 deg) with the arms overhead
    in the open phase; landings absorbed by knee flexion."""
    track, neutral = begin(ctx)
    while ctx.remaining(track) > 2 * ctx.fps:
        seg = track.fork()
        _jacks(ctx, seg, int(ctx.rng.integers(3, 6)))
        pause(ctx, seg, 0.8, 2.5)
        if seg.num_frames > ctx.remaining(track):
            seg = track.fork()
            _jacks(ctx, seg, 3)
            if seg.num_frames > ctx.remaining(track):
                break
        track.extend(seg)
    finish(ctx, track)
    return track.build({"action": "jumping_jacks"})


# ------------------------------------------------------------------------------------- sitting
def _seated_state(ctx: ActionContext, standing: State, seat_h: float) -> State:
    g = ctx.geom
    s = standing.copy()
    pel_y = seat_h + g.seat_offset()
    hip_y = pel_y + float(g.hip_offset[:, 1].mean())
    lt, ls = float(g.thigh.mean()), float(g.shin.mean())
    ankle = _ankle_from_f(g, 0, standing.foot_pos[0])
    tilt = -ctx.u(0, 8) * D
    knee_z = ankle[2] + ls * math.sin(tilt)
    knee_y = ankle[1] + ls * math.cos(tilt)
    dz = math.sqrt(max(lt * lt - (hip_y - knee_y) ** 2, 0.01 * lt * lt))
    hip = np.array([knee_z - dz, hip_y])
    pitch = -ctx.u(0, 8) * D
    s.pelvis = _pelvis_from_hips(g, hip, standing.pelvis[0], pitch)
    s.pelvis[1] = pel_y
    s.root[1] = pitch
    trunk(s, flexion=ctx.u(0, 10) * D)
    s.arms[:, 0] = ctx.u(10, 25) * D
    s.arms[:, 1] = ctx.u(20, 60) * D
    s.ch[list(ELBOWS), 0] = ctx.u(40, 70) * D
    return s


def _fit_pitch(geom: BodyGeometry, state: State) -> None:
    """Lower a forward trunk pitch (root pitch, moved into spine flexion) until the hips are inside
    their flexion limit."""
    for _ in range(12):
        if legs_ok(geom, state, 4 * D) or state.root[1] <= 0.0:
            return
        d = min(4 * D, state.root[1])
        state.root[1] -= d
        state.ch[list(SPINE), 0] += d * SPINE_SPLIT * 0.5


def _sit_down(ctx, tr, seated: State) -> None:
    cur = tr.state
    mid = cur.copy()
    mid.pelvis = 0.45 * cur.pelvis + 0.55 * seated.pelvis
    mid.pelvis[1] = 0.35 * cur.pelvis[1] + 0.65 * seated.pelvis[1] + 0.03
    mid.root[1] = ctx.u(25, 40) * D
    trunk(mid, flexion=ctx.u(5, 15) * D)
    mid.arms[:, 0] = ctx.u(20, 50) * D
    mid.arms[:, 1] = ctx.u(0, 30) * D
    mid.pelvis[1] = min(mid.pelvis[1], max_pelvis_height(ctx.geom, mid) - 0.01)
    _fit_pitch(ctx.geom, mid)
    n1 = ctx.move_frames(ctx.u(1.0, 1.5), state_distance(cur, mid), CAP_SIT)
    n2 = ctx.move_frames(ctx.u(0.8, 1.3), state_distance(mid, seated), CAP_SIT)
    tr.keys([n1, n2], [mid, seated])


def _stand_up(ctx, tr, standing: State) -> None:
    cur = tr.state
    mid = cur.copy()
    mid.root[1] = ctx.u(30, 45) * D
    trunk(mid, flexion=ctx.u(5, 15) * D)
    mid.pelvis = cur.pelvis + np.array([0.0, 0.02, 0.06])
    mid.arms[:, 0] = ctx.u(20, 45) * D
    mid.arms[:, 1] = ctx.u(0, 30) * D
    up = 0.6 * cur.pelvis + 0.4 * standing.pelvis
    mid2 = cur.copy()
    mid2.pelvis = up
    mid2.pelvis[1] = 0.4 * cur.pelvis[1] + 0.6 * standing.pelvis[1]
    mid2.root[1] = ctx.u(20, 30) * D
    trunk(mid2, flexion=ctx.u(5, 10) * D)
    mid2.arms = mid.arms.copy()
    mid2.pelvis[1] = min(mid2.pelvis[1], max_pelvis_height(ctx.geom, mid2) - 0.01)
    _fit_pitch(ctx.geom, mid)
    _fit_pitch(ctx.geom, mid2)
    n1 = ctx.move_frames(ctx.u(0.6, 1.0), state_distance(cur, mid), CAP_SIT)
    n2 = ctx.move_frames(ctx.u(0.6, 1.0), state_distance(mid, mid2), CAP_SIT)
    n3 = ctx.move_frames(ctx.u(0.8, 1.2), state_distance(mid2, standing), CAP_SIT)
    tr.keys([n1, n2, n3], [mid, mid2, standing])


def sit_typing(ctx, tr, seated):
    t = tr.state.copy()
    for s in range(2):
        t.arms[s] = [ctx.u(25, 40) * D, ctx.u(-10, 10) * D, ctx.u(10, 30) * D]
        t.ch[ELBOWS[s]] = [ctx.u(75, 100) * D, 0.0, ctx.u(60, 80) * D]
        t.ch[WRISTS[s], 0] = -ctx.u(5, 20) * D
    trunk(t, flexion=ctx.u(5, 15) * D)
    head(t, flexion=ctx.u(10, 20) * D)
    go(ctx, tr, t, ctx.u(1.0, 1.5), CAP_SIT)
    n = ctx.frames(ctx.u(3.0, 8.0))
    ch = np.broadcast_to(t.ch, (n, 21, 3)).copy()
    arms = np.broadcast_to(t.arms, (n, 2, 3)).copy()
    from empose_core.data.motion.interpolation import smooth_noise
    jitter = smooth_noise(ctx.rng, n, (2, 2), ctx.fps, 0.12) * 3 * D
    env = np.minimum(1.0, np.minimum(np.arange(1, n + 1), n - np.arange(1, n + 1)) / (0.3 * ctx.fps))[:, None, None]
    jitter = jitter * env
    for s in range(2):
        ch[:, WRISTS[s], 0] += jitter[:, s, 0]
        ch[:, ELBOWS[s], 0] += jitter[:, s, 1]
        arms[:, s, 1] += 0.5 * jitter[:, s, 1]
    tr.dense({"ch": ch, "arms": arms}, np.ones((n, 2), dtype=bool))


def sit_touch(ctx, tr, seated):
    s = int(ctx.rng.integers(2))
    base = tr.state.copy()
    for _ in range(int(ctx.rng.integers(2, 6))):
        t = base.copy()
        t.arms[s] = [ctx.u(60, 100) * D, ctx.u(-20, 30) * D, ctx.u(-10, 20) * D]
        t.ch[ELBOWS[s]] = [ctx.u(10, 40) * D, 0.0, ctx.u(40, 80) * D]
        t.ch[WRISTS[s], 0] = -ctx.u(10, 30) * D
        trunk(t, flexion=ctx.u(0, 10) * D, rotation_left=(1 if s == 1 else -1) * ctx.u(0, 10) * D)
        go(ctx, tr, t, ctx.u(0.6, 1.2), CAP_SIT)
        pause(ctx, tr, 0.2, 0.8)
    go(ctx, tr, base, ctx.u(0.8, 1.2), CAP_SIT)


def sit_lean(ctx, tr, seated):
    base = tr.state.copy()
    t = base.copy()
    fwd = ctx.rng.random() < 0.6
    t.root[1] = (ctx.u(10, 25) if fwd else -ctx.u(5, 12)) * D
    trunk(t, flexion=(ctx.u(10, 25) if fwd else -ctx.u(5, 15)) * D)
    if fwd:
        t.arms[:, 0] = ctx.u(20, 40) * D
        t.ch[list(ELBOWS), 0] = ctx.u(60, 90) * D
    go(ctx, tr, t, ctx.u(1.2, 2.0), CAP_SIT)
    pause(ctx, tr, 1.0, 3.0)
    go(ctx, tr, base, ctx.u(1.2, 2.0), CAP_SIT)


def sit_turn(ctx, tr, seated):
    base = tr.state.copy()
    for sgn in (1, -1):
        t = base.copy()
        trunk(t, rotation_left=sgn * ctx.u(20, 35) * D)
        head(t, rotation_left=sgn * ctx.u(10, 30) * D)
        go(ctx, tr, t, ctx.u(1.2, 2.0), CAP_SIT)
        pause(ctx, tr, 0.3, 1.2)
    go(ctx, tr, base, ctx.u(1.0, 1.5), CAP_SIT)


def sit_cross_legs(ctx, tr, seated):
    """Cross one leg over the other: its foot goes up and across in front of the other shin (leg IK
    to that foot target: hip flexion and adduction follow), hold, uncross."""
    g = ctx.geom
    side = int(ctx.rng.integers(2))
    other = 1 - side
    base = tr.state.copy()
    t = base.copy()
    f = base.foot_pos[other].copy()
    toward = -1.0 if side == 0 else 1.0  # the left foot crosses to -x (the right side)
    f[0] = base.foot_pos[other, 0] + toward * ctx.u(-0.02, 0.05)
    f[1] = g.shin.mean() * ctx.u(0.3, 0.45)
    f[2] = base.foot_pos[other, 2] + ctx.u(0.08, 0.18)
    t.foot_pos[side] = f
    t.foot_yaw[side] = base.foot_yaw[side] - toward * ctx.u(5, 20) * D
    t.foot_pitch[side] = ctx.u(10, 30) * D  # toes pointing down a little
    contact = _contact_without(side)
    up = base.copy()  # first lift the foot flat, then cross (a pitched foot would dig its toes in)
    up.foot_pos[side, 1] = 0.08
    tr.move(ctx.frames(ctx.u(0.5, 0.8)), up, contact=contact)
    tr.move(ctx.move_frames(ctx.u(1.0, 1.5), state_distance(up, t), CAP_SIT), t, contact=contact)
    n = ctx.frames(ctx.u(3.0, 8.0))
    tr.hold(n, contact=contact)
    tr.move(ctx.move_frames(ctx.u(1.0, 1.5), state_distance(t, up), CAP_SIT), up, contact=contact)
    tr.move(ctx.frames(ctx.u(0.5, 0.8)), base, contact=contact)


SIT_MENU = [(1.2, sit_typing), (0.9, sit_touch), (0.7, sit_lean), (0.6, sit_turn), (0.8, sit_cross_legs)]


def plan_sitting(ctx: ActionContext) -> MotionPlan:
    """Sitting on a chair (virtual, seat 0.42-0.50 m behind the subject): stand -> sit (trunk pitching
    forward 25-40 deg), while seated typing, touching a screen, leaning, turning the torso and
    crossing the legs, then stand up again; feet on the ground, hips on the seat."""
    track, neutral = begin(ctx)
    standing = track.state.copy()
    seat_h = ctx.u(0.42, 0.50)
    seated = _seated_state(ctx, standing, seat_h)
    stand_frames = int(7.0 * ctx.fps / ctx.speed) + 1  # room kept for going back to the seat and standing up
    while ctx.remaining(track) > stand_frames + int(6 * ctx.fps):
        seg = track.fork()
        _sit_down(ctx, seg, seated)
        if seg.num_frames + stand_frames > ctx.remaining(track):
            break
        track.extend(seg)
        outro = ctx.outro_frames
        ctx.outro_frames = outro + stand_frames
        fill(ctx, track, SIT_MENU, seated)
        ctx.outro_frames = outro
        go(ctx, track, seated, 0.8, CAP_SIT)
        _stand_up(ctx, track, standing)
    finish(ctx, track)
    return track.build({"action": "sitting", "seat_height": seat_h})
