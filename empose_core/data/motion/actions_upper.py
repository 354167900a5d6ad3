"""Standing actions of the upper body: ``arms`` (range of motion), ``arms_fast``,
``head_and_shoulders`` and ``calibration``.

Both feet stay planted where the T-pose put them (the legs follow the pelvis through the IK); each
generator strings randomly chosen segments together until the clip's frame budget is used. Angles
in radians (``D`` converts degrees), durations in seconds before tempo scaling.
"""
from __future__ import annotations

import math

import numpy as np

from empose_core.data.motion.plan import MotionPlan, State, Track
from empose_core.data.motion.stance import (COLLARS, D, ELBOWS, L_ELBOW, L_WRIST, R_ELBOW, R_WRIST, WRISTS,
                                            ActionContext, begin, finish, head, state_distance, trunk)

# Peak angular speed caps (rad/s, before noise) per action: slow range of motion, fast arms,
# head and shoulders, calibration (mostly still).
CAP_ARMS = 2.3
CAP_FAST = 9.5
CAP_HEAD = 3.0
CAP_CALIB = 0.8


def go(ctx: ActionContext, tr: Track, target: State, seconds: float, cap: float, noise: float = 1.0) -> None:
    """Min-jerk move to ``target`` lasting ``seconds`` (tempo-scaled), slower if ``cap`` requires."""
    tr.move(ctx.move_frames(seconds, state_distance(tr.state, target), cap), target, noise=noise)


def pause(ctx: ActionContext, tr: Track, lo: float, hi: float) -> None:
    tr.hold(ctx.frames(ctx.u(lo, hi)))


def groups_for(ctx: ActionContext, modes=("both", "left", "right", "alternate")) -> list[list[int]]:
    """Which arms move together: both, one, or one after the other."""
    mode = ctx.choice(modes)
    return {"both": [[0, 1]], "left": [[0]], "right": [[1]], "alternate": [[0], [1]]}[mode]


def align_plane(ctx: ActionContext, tr: Track, sides, azimuth: float, cap: float) -> None:
    """Turn hanging arms into the plane of the next raise (a small visible change while low)."""
    t = tr.state.copy()
    for s in sides:
        t.arms[s, 1] = azimuth
    go(ctx, tr, t, 0.4, cap)


def fill(ctx: ActionContext, track: Track, menu: list[tuple[float, object]], neutral: State, min_left_s: float = 1.0) -> None:
    """Append random segments from ``menu`` (weight, builder(ctx, track, neutral)) while they fit."""
    weights = np.array([w for w, _ in menu], dtype=np.float64)
    weights /= weights.sum()
    failures = 0
    while ctx.remaining(track) > min_left_s * ctx.fps and failures < 4:
        builder = menu[int(ctx.rng.choice(len(menu), p=weights))][1]
        seg = track.fork()
        builder(ctx, seg, neutral)
        if seg.num_frames <= ctx.remaining(track):
            track.extend(seg)
            failures = 0
        else:
            failures += 1


# ----------------------------------------------------------------------------------------- arms ROM
def _sweep(ctx: ActionContext, tr: Track, neutral: State, azimuth, elev_range, twist=lambda e: 0.0) -> None:
    a = ctx.amplitude
    for group in groups_for(ctx):
        align_plane(ctx, tr, group, azimuth, CAP_ARMS)
        for _ in range(int(ctx.rng.integers(1, 3))):
            up = tr.state.copy()
            e = a * ctx.u(*elev_range) * D
            for s in group:
                up.arms[s] = [e, azimuth + ctx.u(-5, 5) * D, twist(e)]
                up.ch[ELBOWS[s], 0] = ctx.u(0, 6) * D
            go(ctx, tr, up, ctx.u(2.0, 4.0), CAP_ARMS)
            pause(ctx, tr, 0.1, 0.6)
            down = tr.state.copy()
            for s in group:
                down.arms[s] = [neutral.arms[s, 0], azimuth, neutral.arms[s, 2]]
                down.ch[ELBOWS[s]] = neutral.ch[ELBOWS[s]]
            go(ctx, tr, down, ctx.u(2.0, 4.0), CAP_ARMS)
    t = tr.state.copy()
    t.arms[:, 1] = neutral.arms[:, 1]
    go(ctx, tr, t, 0.4, CAP_ARMS)


def arms_flexion(ctx, tr, neutral):
    _sweep(ctx, tr, neutral, 0.0, (140, 170))


def arms_abduction(ctx, tr, neutral):
    # Above the horizontal the arm rotates externally (palms turn up), as people do.
    _sweep(ctx, tr, neutral, 90 * D, (130, 170), twist=lambda e: -0.5 * max(e - 90 * D, 0.0))


def arms_horizontal(ctx, tr, neutral):
    """Arms raised sideways to the horizontal, swung forward across the chest and back."""
    a = ctx.amplitude
    up = tr.state.copy()
    up.arms[:, 0] = 90 * D
    up.arms[:, 1] = 90 * D
    up.ch[list(ELBOWS), 0] = ctx.u(0, 8) * D
    go(ctx, tr, up, ctx.u(2, 3), CAP_ARMS)
    for _ in range(int(ctx.rng.integers(1, 3))):
        fwd = tr.state.copy()
        fwd.arms[:, 1] = -a * ctx.u(20, 40) * D
        go(ctx, tr, fwd, ctx.u(2, 3.5), CAP_ARMS)
        back = tr.state.copy()
        back.arms[:, 1] = (90 + a * ctx.u(10, 30)) * D
        go(ctx, tr, back, ctx.u(2.5, 4), CAP_ARMS)
    mid = tr.state.copy()
    mid.arms[:, 1] = 90 * D
    go(ctx, tr, mid, ctx.u(1, 2), CAP_ARMS)
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(2, 3), CAP_ARMS)


def _arms_like(cur: State, neutral: State) -> State:
    t = cur.copy()
    t.arms = neutral.arms.copy()
    for r in (L_ELBOW, R_ELBOW, L_WRIST, R_WRIST):
        t.ch[r] = neutral.ch[r]
    return t


def arms_rotation(ctx, tr, neutral):
    """Internal/external rotation at 90 deg abduction with the elbows bent 90 deg."""
    a = ctx.amplitude
    group = ctx.choice([[0, 1], [0], [1]])
    up = tr.state.copy()
    for s in group:
        up.arms[s] = [90 * D, 90 * D, 0.0]
        up.ch[ELBOWS[s], 0] = 90 * D
    go(ctx, tr, up, ctx.u(2, 3), CAP_ARMS)
    for _ in range(int(ctx.rng.integers(1, 3))):
        for tw in (a * ctx.u(50, 70) * D, -a * ctx.u(60, 90) * D):
            t = tr.state.copy()
            t.arms[group, 2] = tw
            go(ctx, tr, t, ctx.u(1.5, 3), CAP_ARMS)
    t = tr.state.copy()
    t.arms[group, 2] = 0.0
    go(ctx, tr, t, ctx.u(1, 2), CAP_ARMS)
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(2, 3), CAP_ARMS)


def arms_elbow(ctx, tr, neutral):
    """Elbow flexion-extension with the upper arms hanging, palms forward or neutral."""
    a = ctx.amplitude
    group = ctx.choice([[0, 1], [0], [1]])
    pron = ctx.choice([0.0, -60 * D])
    for _ in range(int(ctx.rng.integers(1, 4))):
        t = tr.state.copy()
        for s in group:
            t.ch[ELBOWS[s], 0] = a * ctx.u(120, 145) * D
            t.ch[ELBOWS[s], 2] = pron
        go(ctx, tr, t, ctx.u(1.5, 3), CAP_ARMS)
        t = tr.state.copy()
        for s in group:
            t.ch[ELBOWS[s], 0] = ctx.u(0, 10) * D
        go(ctx, tr, t, ctx.u(1.5, 3), CAP_ARMS)
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(1, 2), CAP_ARMS)


def arms_forearm(ctx, tr, neutral):
    """Pronation/supination and wrist flexion/extension/deviation with the elbows bent 90 deg."""
    a = ctx.amplitude
    t = tr.state.copy()
    t.arms[:, 0] = ctx.u(10, 25) * D
    t.arms[:, 1] = ctx.u(40, 80) * D
    t.ch[list(ELBOWS), 0] = 90 * D
    go(ctx, tr, t, ctx.u(1.5, 2.5), CAP_ARMS)
    for _ in range(int(ctx.rng.integers(1, 3))):
        for p in (a * ctx.u(60, 80) * D, -a * ctx.u(60, 80) * D):
            t = tr.state.copy()
            t.ch[list(ELBOWS), 2] = p
            go(ctx, tr, t, ctx.u(1.2, 2.5), CAP_ARMS)
    t = tr.state.copy()
    t.ch[list(ELBOWS), 2] = 0.0
    go(ctx, tr, t, 1.0, CAP_ARMS)
    for col, lo, hi in ((0, 50, 70), (0, -65, -45), (1, 10, 20), (1, -30, -20)):
        t = tr.state.copy()
        t.ch[list(WRISTS), col] = a * ctx.u(lo, hi) * D
        go(ctx, tr, t, ctx.u(1.0, 2.0), CAP_ARMS)
    t = tr.state.copy()
    t.ch[list(WRISTS)] = neutral.ch[list(WRISTS)]
    go(ctx, tr, t, 1.0, CAP_ARMS)
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(1.5, 2.5), CAP_ARMS)


def arms_swings(ctx, tr, neutral):
    """Straight-arm pendulum swings, the arms in anti-phase (or together)."""
    a = ctx.amplitude
    together = ctx.rng.random() < 0.3
    amp_f, amp_b = a * ctx.u(40, 70) * D, a * ctx.u(25, 45) * D
    align_plane(ctx, tr, [0, 1], 0.0, CAP_ARMS)
    for k in range(int(ctx.rng.integers(2, 5))):
        t = tr.state.copy()
        sgn = 1 if k % 2 == 0 else -1
        for s in range(2):
            d = sgn if (together or s == 0) else -sgn
            t.arms[s] = [amp_f if d > 0 else amp_b, 0.0 if d > 0 else 180 * D, 0.0]
        t.ch[list(ELBOWS), 0] = ctx.u(0, 10) * D
        go(ctx, tr, t, ctx.u(0.9, 1.6), CAP_ARMS)
    down = tr.state.copy()
    for s in range(2):
        down.arms[s] = [neutral.arms[s, 0], 0.0 if tr.state.arms[s, 1] < 90 * D else 180 * D, 0.0]
    go(ctx, tr, down, ctx.u(1, 1.6), CAP_ARMS)
    go(ctx, tr, _arms_like(tr.state, neutral), 0.6, CAP_ARMS)


def arms_cross(ctx, tr, neutral):
    """Fold the arms across the chest, hold, release."""
    a = ctx.amplitude
    t = tr.state.copy()
    for s in range(2):
        t.arms[s] = [ctx.u(35, 50) * D, -ctx.u(25, 45) * D * a, ctx.u(30, 50) * D]
        t.ch[ELBOWS[s], 0] = ctx.u(110, 130) * D
        t.ch[ELBOWS[s], 2] = ctx.u(-20, 10) * D
    go(ctx, tr, t, ctx.u(2, 3), CAP_ARMS)
    pause(ctx, tr, 0.8, 2.0)
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(2, 3), CAP_ARMS)


def arms_clap(ctx, tr, neutral):
    """Clap with straight arms in front, then behind the back, a few times."""
    g = ctx.geom
    arm = float(np.linalg.norm(g.joints[20] - g.joints[16]))
    half = abs(float(g.joints[16, 0]))
    az_front = -math.asin(min(0.9, half / max(arm, 1e-3)))
    align_plane(ctx, tr, [0, 1], 0.0, CAP_ARMS)
    for _ in range(int(ctx.rng.integers(2, 4))):
        t = tr.state.copy()
        t.arms[:, 0] = ctx.u(75, 90) * D
        t.arms[:, 1] = az_front
        t.arms[:, 2] = 0.0
        t.ch[list(ELBOWS), 0] = ctx.u(0, 5) * D
        t.ch[list(ELBOWS), 2] = -80 * D  # palms facing each other
        go(ctx, tr, t, ctx.u(1.2, 2), CAP_ARMS)
        t = tr.state.copy()
        t.arms[:, 0] = ctx.u(35, 48) * D
        t.arms[:, 1] = math.pi - az_front  # behind, towards the midline
        go(ctx, tr, t, ctx.u(1.2, 2), CAP_ARMS)
    t = tr.state.copy()
    t.arms[:, 0] = neutral.arms[:, 0]
    t.ch[list(ELBOWS), 2] = 0.0
    go(ctx, tr, t, 1.0, CAP_ARMS)
    go(ctx, tr, _arms_like(tr.state, neutral), 0.8, CAP_ARMS)


ARMS_MENU = [(1.0, arms_flexion), (1.0, arms_abduction), (0.8, arms_horizontal), (0.8, arms_rotation),
             (0.7, arms_elbow), (0.6, arms_forearm), (0.8, arms_swings), (0.6, arms_cross), (0.7, arms_clap)]


def plan_arms(ctx: ActionContext) -> MotionPlan:
    """Arms range of motion: slow single-channel sweeps (flexion, abduction, horizontal ab/adduction,
    rotation at 90 deg abduction, elbow, forearm and wrist), arm swings, crossing the arms and
    clapping in front of and behind the body; torso nearly still. Peak speed ~2.3 rad/s."""
    track, neutral = begin(ctx)
    fill(ctx, track, ARMS_MENU, neutral)
    finish(ctx, track)
    return track.build({"action": "arms"})


# ---------------------------------------------------------------------------------------- arms fast
def _random_arm(ctx: ActionContext, t: State, s: int, reach: bool = False) -> None:
    e = ctx.u(20, 150) * D
    az = ctx.u(-40, 110) * D if not reach else ctx.u(-45, 10) * D
    if az < 0:  # across the body: keep the adduction (e sin az) inside the -60 deg limit
        e = min(e, 55 * D / max(math.sin(-az), 1e-3))
    if az > 90 * D:  # behind the frontal plane: keep the extension (e cos az) inside -50 deg
        e = min(e, 45 * D / max(-math.cos(az), 1e-3))
    t.arms[s] = [e, az, ctx.u(-40, 40) * D]
    t.ch[ELBOWS[s], 0] = ctx.u(0, 120) * D if not reach else ctx.u(0, 30) * D
    t.ch[ELBOWS[s], 2] = ctx.u(-60, 70) * D
    t.ch[WRISTS[s], 0] = ctx.u(-40, 50) * D


def fast_punches(ctx, tr, neutral):
    """Boxing: guard, alternating straight punches, small trunk counter-rotation."""
    guard = tr.state.copy()
    for s in range(2):
        guard.arms[s] = [ctx.u(30, 45) * D, -ctx.u(0, 20) * D, ctx.u(10, 30) * D]
        guard.ch[ELBOWS[s]] = [ctx.u(115, 135) * D, 0.0, ctx.u(30, 60) * D]
    go(ctx, tr, guard, ctx.u(0.6, 1.0), CAP_FAST)
    side = int(ctx.rng.integers(2))
    for _ in range(int(ctx.rng.integers(4, 11))):
        hit = guard.copy()
        hit.arms[side] = [ctx.u(80, 95) * D, -ctx.u(5, 20) * D, ctx.u(0, 20) * D]
        hit.ch[ELBOWS[side]] = [ctx.u(0, 10) * D, 0.0, ctx.u(60, 80) * D]
        trunk(hit, rotation_left=(-1 if side == 0 else 1) * ctx.u(8, 15) * D)
        go(ctx, tr, hit, ctx.u(0.2, 0.3), CAP_FAST)
        go(ctx, tr, guard, ctx.u(0.25, 0.4), CAP_FAST)
        side = 1 - side if ctx.rng.random() < 0.8 else side
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(0.6, 1.0), CAP_FAST)


def fast_wave(ctx, tr, neutral):
    """Waving one raised arm (elbow and shoulder rotation oscillating at 2-3 Hz)."""
    s = int(ctx.rng.integers(2))
    up = tr.state.copy()
    up.arms[s] = [ctx.u(120, 150) * D, ctx.u(50, 90) * D, 0.0]
    up.ch[ELBOWS[s], 0] = ctx.u(30, 50) * D
    go(ctx, tr, up, ctx.u(0.5, 0.8), CAP_FAST)
    n = ctx.frames(ctx.u(1.5, 3.0))
    amp = ctx.u(15, 30) * D
    f = min(ctx.u(1.5, 2.5) * ctx.speed, 0.9 * CAP_FAST / (2 * math.pi * amp))  # peak 2 pi f amp
    tt = np.arange(1, n + 1) / ctx.fps
    env = np.minimum(1.0, np.minimum(tt, tt[-1] - tt) / 0.25)
    arms = np.broadcast_to(up.arms, (n, 2, 3)).copy()
    ch = np.broadcast_to(up.ch, (n, 21, 3)).copy()
    arms[:, s, 2] = up.arms[s, 2] + amp * env * np.sin(2 * math.pi * f * tt)
    ch[:, ELBOWS[s], 0] = up.ch[ELBOWS[s], 0] + 0.5 * amp * env * np.sin(2 * math.pi * f * tt + 0.5)
    tr.dense({"arms": arms, "ch": ch}, np.ones((n, 2), dtype=bool))
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(0.6, 1.0), CAP_FAST)


def fast_circles(ctx, tr, neutral):
    """Arm circles at shoulder height, forward or backward, both arms."""
    up = tr.state.copy()
    up.arms[:, 0] = 90 * D
    up.arms[:, 1] = 90 * D
    up.ch[list(ELBOWS), 0] = ctx.u(0, 8) * D
    go(ctx, tr, up, ctx.u(0.8, 1.2), CAP_FAST)
    n = ctx.frames(ctx.u(2.0, 4.0))
    r0 = ctx.amplitude * ctx.u(25, 40) * D
    # the swing plane turns at ~2 sin(65 deg) of the circle's rate: cap the frequency for that
    f = min(ctx.u(1.0, 1.6) * ctx.speed, 0.9 * CAP_FAST / (2 * math.pi * r0 * 1.9)) * ctx.choice([1.0, -1.0])
    tt = np.arange(1, n + 1) / ctx.fps
    env = np.minimum(1.0, np.minimum(tt, tt[-1] - tt) / 0.4)
    r = r0 * env
    arms = np.broadcast_to(up.arms, (n, 2, 3)).copy()
    ph = 2 * math.pi * f * tt
    arms[:, :, 0] = 90 * D + (r * np.sin(ph))[:, None]
    arms[:, :, 1] = 90 * D + (r * np.cos(ph))[:, None]
    tr.dense({"arms": arms}, np.ones((n, 2), dtype=bool))
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(0.8, 1.2), CAP_FAST)


def fast_random(ctx, tr, neutral):
    """Beat-Saber-like slashes and fast reaches: random arm keyframes every 0.25-0.8 s (Catmull-Rom)."""
    n_keys = int(ctx.rng.integers(5, 12))
    states, durs = [], []
    cur = tr.state
    for _ in range(n_keys):
        t = cur.copy()
        for s in range(2):
            if ctx.rng.random() < 0.8:
                _random_arm(ctx, t, s, reach=ctx.rng.random() < 0.3)
        trunk(t, flexion=ctx.u(-3, 10) * D, rotation_left=ctx.u(-20, 20) * D, lateral_left=ctx.u(-8, 8) * D)
        n = ctx.move_frames(ctx.u(0.25, 0.8), state_distance(cur, t), CAP_FAST * 0.8)
        states.append(t)
        durs.append(n)
        cur = t
    end = _arms_like(cur, neutral)
    trunk(end)
    states.append(end)
    durs.append(ctx.move_frames(0.8, state_distance(cur, end), CAP_FAST * 0.8))
    tr.keys(durs, states)


def fast_wrists(ctx, tr, neutral):
    """Forearms rolling around each other in front of the chest (2 Hz)."""
    t = tr.state.copy()
    t.arms[:, 0] = ctx.u(40, 55) * D
    t.arms[:, 1] = -ctx.u(5, 20) * D
    t.ch[list(ELBOWS), 0] = ctx.u(80, 100) * D
    go(ctx, tr, t, ctx.u(0.6, 1.0), CAP_FAST)
    n = ctx.frames(ctx.u(1.5, 3.0))
    r0 = ctx.u(12, 20) * D
    f = min(ctx.u(1.5, 2.5) * ctx.speed, 0.9 * CAP_FAST / (2 * math.pi * 1.6 * r0)) * ctx.choice([1.0, -1.0])
    tt = np.arange(1, n + 1) / ctx.fps
    env = np.minimum(1.0, np.minimum(tt, tt[-1] - tt) / 0.3)
    r = r0 * env
    arms = np.broadcast_to(t.arms, (n, 2, 3)).copy()
    ch = np.broadcast_to(t.ch, (n, 21, 3)).copy()
    for s, ph0 in ((0, 0.0), (1, math.pi)):
        ph = 2 * math.pi * f * tt + ph0
        arms[:, s, 0] = t.arms[s, 0] + r * np.sin(ph)
        ch[:, ELBOWS[s], 0] = t.ch[ELBOWS[s], 0] + 1.2 * r * np.cos(ph)
    tr.dense({"arms": arms, "ch": ch}, np.ones((n, 2), dtype=bool))
    go(ctx, tr, _arms_like(tr.state, neutral), ctx.u(0.6, 1.0), CAP_FAST)


FAST_MENU = [(1.0, fast_punches), (0.7, fast_wave), (0.7, fast_circles), (1.4, fast_random), (0.6, fast_wrists)]


def plan_arms_fast(ctx: ActionContext) -> MotionPlan:
    """Fast arms: punches, waving, arm circles, Beat-Saber-like slashes and reaches (random keys
    every 0.25-0.8 s), forearms rolling around each other; small trunk counter-rotation.
    Peak speeds up to ~10 rad/s at shoulders and elbows."""
    track, neutral = begin(ctx)
    fill(ctx, track, FAST_MENU, neutral)
    finish(ctx, track)
    return track.build({"action": "arms_fast"})


# ------------------------------------------------------------------------------ head and shoulders
def hs_nod(ctx, tr, neutral):
    a = ctx.amplitude
    for _ in range(int(ctx.rng.integers(2, 4))):
        for flex in (a * ctx.u(35, 50) * D, -a * ctx.u(35, 55) * D):
            t = tr.state.copy()
            head(t, flexion=flex)
            go(ctx, tr, t, ctx.u(0.6, 1.2), CAP_HEAD)
    t = tr.state.copy()
    head(t)
    go(ctx, tr, t, 1.0, CAP_HEAD)


def hs_turn(ctx, tr, neutral):
    a = ctx.amplitude
    for _ in range(int(ctx.rng.integers(1, 3))):
        for sgn in (1, -1):
            t = tr.state.copy()
            head(t, rotation_left=sgn * a * ctx.u(50, 70) * D)
            go(ctx, tr, t, ctx.u(0.8, 1.6), CAP_HEAD)
    t = tr.state.copy()
    head(t)
    go(ctx, tr, t, 1.0, CAP_HEAD)


def hs_roll(ctx, tr, neutral):
    """Head rolls: lateral bends left-right, or circles (flexion and lateral bend in quadrature)."""
    a = ctx.amplitude
    if ctx.rng.random() < 0.5:
        for _ in range(int(ctx.rng.integers(1, 3))):
            for sgn in (1, -1):
                t = tr.state.copy()
                head(t, lateral_left=sgn * a * ctx.u(30, 45) * D)
                go(ctx, tr, t, ctx.u(0.8, 1.6), CAP_HEAD)
    else:
        n = ctx.frames(ctx.u(3.0, 6.0))
        f = ctx.speed / ctx.u(2.0, 3.0) * ctx.choice([1.0, -1.0])
        tt = np.arange(1, n + 1) / ctx.fps
        env = np.minimum(1.0, np.minimum(tt, tt[-1] - tt) / 0.6)
        r = a * ctx.u(25, 35) * D * env
        ch = np.broadcast_to(tr.state.ch, (n, 21, 3)).copy()
        from empose_core.data.motion.stance import HEAD, NECK
        for row in (NECK, HEAD):
            ch[:, row, 0] = tr.state.ch[row, 0] + 0.5 * r * np.sin(2 * math.pi * f * tt)
            ch[:, row, 1] = tr.state.ch[row, 1] + 0.5 * r * np.cos(2 * math.pi * f * tt) - 0.5 * r
        tr.dense({"ch": ch}, np.ones((n, 2), dtype=bool))
    t = tr.state.copy()
    head(t)
    go(ctx, tr, t, 1.0, CAP_HEAD)


def hs_shrug(ctx, tr, neutral):
    for _ in range(int(ctx.rng.integers(2, 5))):
        t = tr.state.copy()
        t.ch[list(COLLARS), 0] = ctx.u(12, 20) * D
        go(ctx, tr, t, ctx.u(0.4, 0.8), CAP_HEAD)
        pause(ctx, tr, 0.0, 0.3)
        t = tr.state.copy()
        t.ch[list(COLLARS), 0] = neutral.ch[list(COLLARS), 0]
        go(ctx, tr, t, ctx.u(0.6, 1.2), CAP_HEAD)


def hs_shoulder_roll(ctx, tr, neutral):
    """Shoulder rolls: clavicle elevation and protraction in quadrature, forwards or backwards."""
    n = ctx.frames(ctx.u(3.0, 6.0))
    f = ctx.speed / ctx.u(1.0, 1.6) * ctx.choice([1.0, -1.0])
    tt = np.arange(1, n + 1) / ctx.fps
    env = np.minimum(1.0, np.minimum(tt, tt[-1] - tt) / 0.5)
    ch = np.broadcast_to(tr.state.ch, (n, 21, 3)).copy()
    el, pr = ctx.u(7, 10) * D * env, ctx.u(10, 14) * D * env
    for row in COLLARS:
        ch[:, row, 0] = tr.state.ch[row, 0] + el * (1 - np.cos(2 * math.pi * f * tt))
        ch[:, row, 1] = tr.state.ch[row, 1] + pr * np.sin(2 * math.pi * f * tt)
    tr.dense({"ch": ch}, np.ones((n, 2), dtype=bool))


def hs_torso_turn(ctx, tr, neutral):
    a = ctx.amplitude
    arms_out = ctx.rng.random() < 0.4
    for _ in range(int(ctx.rng.integers(1, 3))):
        for sgn in (1, -1):
            t = tr.state.copy()
            trunk(t, rotation_left=sgn * a * ctx.u(30, 45) * D)
            t.root[0] = neutral.root[0] + sgn * ctx.u(5, 12) * D
            if arms_out:
                t.arms[:, 0] = ctx.u(60, 85) * D
            go(ctx, tr, t, ctx.u(1.0, 1.8), CAP_HEAD)
    t = tr.state.copy()
    trunk(t)
    t.root[0] = neutral.root[0]
    t.arms = neutral.arms.copy()
    go(ctx, tr, t, ctx.u(1.0, 1.5), CAP_HEAD)


def hs_side_bend(ctx, tr, neutral):
    a = ctx.amplitude
    for sgn in (1, -1):
        t = tr.state.copy()
        trunk(t, lateral_left=sgn * a * ctx.u(20, 35) * D)
        go(ctx, tr, t, ctx.u(1.0, 1.8), CAP_HEAD)
    t = tr.state.copy()
    trunk(t)
    go(ctx, tr, t, 1.2, CAP_HEAD)


def hs_bend_over(ctx, tr, neutral):
    """Bend over (hips and spine), move the arms around hanging below the chest, come back up."""
    a = ctx.amplitude
    pitch = a * ctx.u(35, 60) * D
    spine = a * ctx.u(30, 60) * D
    t = tr.state.copy()
    t.root[1] = pitch
    trunk(t, flexion=spine)
    head(t, flexion=-ctx.u(0, 20) * D)
    back = ctx.geom.leg_length * ctx.u(0.12, 0.2)
    t.pelvis = neutral.pelvis + _heading_vec(neutral.root[0]) * (-back)
    hang = min(150 * D, pitch + spine)  # arms hanging towards the floor
    t.arms[:, 0] = hang
    t.arms[:, 1] = 0.0
    go(ctx, tr, t, ctx.u(2.0, 3.0), CAP_HEAD)
    base = tr.state.copy()
    for _ in range(int(ctx.rng.integers(2, 5))):
        k = base.copy()
        for s in range(2):
            k.arms[s, 0] = np.clip(hang + ctx.u(-40, 30) * D, 0.0, 165 * D)
            k.arms[s, 1] = ctx.u(-30, 60) * D
            k.ch[ELBOWS[s], 0] = ctx.u(0, 60) * D
        go(ctx, tr, k, ctx.u(0.8, 1.5), CAP_HEAD)
    go(ctx, tr, base, 1.0, CAP_HEAD)
    end = neutral.copy()
    end.arms[:, 1] = 0.0
    go(ctx, tr, end, ctx.u(2.0, 3.0), CAP_HEAD)
    go(ctx, tr, neutral, 0.6, CAP_HEAD)


def _heading_vec(yaw: float) -> np.ndarray:
    return np.array([math.sin(yaw), 0.0, math.cos(yaw)])


HS_MENU = [(1.0, hs_nod), (1.0, hs_turn), (0.8, hs_roll), (0.8, hs_shrug), (0.8, hs_shoulder_roll),
           (0.8, hs_torso_turn), (0.5, hs_side_bend), (0.7, hs_bend_over)]


def plan_head_and_shoulders(ctx: ActionContext) -> MotionPlan:
    """Head and shoulders: nodding, turning and rolling the head, shrugs, shoulder rolls forwards and
    backwards, torso rotation and side bends, bending over with the arms moving around."""
    track, neutral = begin(ctx)
    fill(ctx, track, HS_MENU, neutral)
    finish(ctx, track)
    return track.build({"action": "head_and_shoulders"})


# ------------------------------------------------------------------------------------- calibration
def _head_left_right(ctx, tr):
    for sgn in (1, -1):
        t = tr.state.copy()
        head(t, rotation_left=sgn * ctx.u(20, 35) * D)
        go(ctx, tr, t, ctx.u(0.6, 0.9), CAP_CALIB)
        pause(ctx, tr, 0.1, 0.3)
    t = tr.state.copy()
    head(t)
    go(ctx, tr, t, ctx.u(0.5, 0.8), CAP_CALIB)


def _wrist_rotations(ctx, tr):
    for p in (ctx.u(15, 25) * D, -ctx.u(15, 25) * D, 0.0):
        t = tr.state.copy()
        t.ch[list(ELBOWS), 2] = p
        go(ctx, tr, t, ctx.u(0.5, 0.8), CAP_CALIB)


def _leg_raise(ctx, tr, side: int) -> None:
    """Weight over the other foot, one leg raise (hip and knee flexion), down again."""
    from empose_core.data.motion.actions_lower import _raise  # (actions_lower imports this module)
    from empose_core.data.motion.stance import HIPS, KNEES
    off = {(HIPS, 0): ctx.u(30, 45) * D * ctx.amplitude, (KNEES, 0): ctx.u(20, 45) * D}
    _raise(ctx, tr, side, off, ctx.u(0.7, 1.0), ctx.u(0.2, 0.5), cap=CAP_CALIB, clear_s=1.2)


def try_add(ctx: ActionContext, track: Track, builder, *args, spare_s: float = 0.0) -> bool:
    """Build a segment on a fork and keep it if it fits the budget (leaving ``spare_s`` seconds)."""
    seg = track.fork()
    builder(ctx, seg, *args)
    if seg.num_frames <= ctx.remaining(track) - int(spare_s * ctx.fps):
        track.extend(seg)
        return True
    return False


def _calib_tpose_part(ctx, tr):
    pause(ctx, tr, 0.2, 0.5)
    _head_left_right(ctx, tr)
    pause(ctx, tr, 0.1, 0.3)
    _wrist_rotations(ctx, tr)
    pause(ctx, tr, 0.1, 0.3)


def _calib_front_part(ctx, tr, wrists: bool = True):
    front = tr.state.copy()
    front.arms[:, 1] = 0.0
    go(ctx, tr, front, ctx.u(0.9, 1.3), 1.0)
    pause(ctx, tr, 0.1, 0.3)
    _head_left_right(ctx, tr)
    if wrists:
        pause(ctx, tr, 0.1, 0.3)
        _wrist_rotations(ctx, tr)


def _calib_arms_down(ctx, tr, neutral):
    go(ctx, tr, neutral, ctx.u(0.9, 1.3), 1.0)
    pause(ctx, tr, 0.1, 0.4)


def _calib_leg(ctx, tr, side):
    _leg_raise(ctx, tr, side)
    pause(ctx, tr, 0.1, 0.4)


def plan_calibration(ctx: ActionContext) -> MotionPlan:
    """Calibration: in the T-pose turn the head left and right and rotate the wrists; the same with
    the arms stretched in front; then arms down and one leg raise each; small, slow moves with
    short holds. Parts that do not fit a short clip are left out."""
    track, neutral = begin(ctx, arms_down=False)
    order = (0, 1) if ctx.rng.random() < 0.5 else (1, 0)
    tpose = (_calib_tpose_part,)
    down = (_calib_arms_down, neutral)
    legs = [(_calib_leg, order[0]), (_calib_leg, order[1])]
    # the full protocol, or shorter variants when the clip is short (the leg raises come before
    # the wrist rotations with the arms in front)
    variants = [[tpose, (_calib_front_part, True), down] + legs, [tpose, (_calib_front_part, False), down] + legs,
                [tpose, down] + legs, [tpose, down, legs[0]], [tpose, down], [tpose]]
    for steps in variants:
        trial = track.fork()
        for step in steps:
            step[0](ctx, trial, *step[1:])
        if trial.num_frames <= ctx.remaining(track):
            track.extend(trial)
            break
    finish(ctx, track)
    return track.build({"action": "calibration"})
