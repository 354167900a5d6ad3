"""Motion plans: what an action generator produces before IK, noise and ground contact.

A :class:`MotionPlan` is dense (one row per frame, float64 numpy, radians and metres, SMPL frame with
the ground at y = 0) and says, per frame:

* ``ch`` ``(T, 21, 3)``: anatomical channels of the body joints (``limits.JOINT_CHANNELS``). For the
  legs (hips, knees, ankles) they are *offsets* added to the leg IK solution (zero for a planted
  foot; a raised leg is the standing IK solution plus the offset). The shoulder rows are ignored:
  the arms are given by ``arms``.
* ``arms`` ``(T, 2, 3)``: left/right shoulder as (elevation, plane azimuth, internal rotation):
  elevation from hanging (0) to overhead (pi), azimuth 0 = forward flexion plane, +pi/2 = abduction
  (frontal) plane, negative = across the body, pi = behind. Converted to the exponential-map swing
  ``flexion = e cos(azimuth)``, ``abduction = e sin(azimuth)``. T-pose = (pi/2, pi/2, 0).
* ``root`` ``(T, 3)``: pelvis yaw (about +y), pitch (forward tilt, about +x), roll (about +z), the
  global root rotation being ``R_y(yaw) R_x(pitch) R_z(roll)``.
* ``pelvis`` ``(T, 3)``: world position of the pelvis joint (not SMPL's trans).
* ``foot_pos`` ``(T, 2, 3)``, ``foot_yaw`` ``(T, 2)``, ``foot_pitch`` ``(T, 2)``: targets of the foot
  reference points and rotations (``skeleton`` module doc), used by the leg IK on every frame.
* ``contact`` ``(T, 2)`` bool: the foot is on the ground (stance); ``noise`` ``(T,)``: scale of the
  naturalness noise (small during the T-pose holds).

:class:`Track` builds a plan from keyframed states and dense chunks.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from empose_core.data.motion.interpolation import interpolate_catmull_rom, min_jerk
from empose_core.data.motion.limits import mirror_channels_np

_FIELDS = ("ch", "arms", "root", "pelvis", "foot_pos", "foot_yaw", "foot_pitch")


@dataclass
class State:
    """One keyframe of a plan (the per-frame fields of :class:`MotionPlan` without time)."""

    ch: np.ndarray
    arms: np.ndarray
    root: np.ndarray
    pelvis: np.ndarray
    foot_pos: np.ndarray
    foot_yaw: np.ndarray
    foot_pitch: np.ndarray

    def copy(self) -> "State":
        return State(*(np.array(getattr(self, f), dtype=np.float64, copy=True) for f in _FIELDS))

    def set(self, **kw) -> "State":
        """A copy with some fields replaced."""
        s = self.copy()
        for k, v in kw.items():
            setattr(s, k, np.array(v, dtype=np.float64, copy=True))
        return s


@dataclass
class MotionPlan:
    """Dense plan of a clip; see the module doc for the fields. ``T`` frames at ``fps``."""

    fps: float
    ch: np.ndarray
    arms: np.ndarray
    root: np.ndarray
    pelvis: np.ndarray
    foot_pos: np.ndarray
    foot_yaw: np.ndarray
    foot_pitch: np.ndarray
    contact: np.ndarray
    noise: np.ndarray
    info: dict = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return int(self.ch.shape[0])

    def mirrored(self) -> "MotionPlan":
        """Left/right reflection (x -> -x): sides swapped, yaw and roll negated."""
        arms = self.arms[:, ::-1].copy()
        root = self.root.copy()
        root[:, 0] *= -1.0
        root[:, 2] *= -1.0
        pelvis = self.pelvis.copy()
        pelvis[:, 0] *= -1.0
        feet = self.foot_pos[:, ::-1].copy()
        feet[..., 0] *= -1.0
        return replace(self, ch=mirror_channels_np(self.ch), arms=arms, root=root, pelvis=pelvis,
                       foot_pos=feet, foot_yaw=-self.foot_yaw[:, ::-1], foot_pitch=self.foot_pitch[:, ::-1].copy(),
                       contact=self.contact[:, ::-1].copy())

    def rotated(self, heading: float) -> "MotionPlan":
        """The whole clip turned by ``heading`` rad about the vertical axis through the origin."""
        c, s = np.cos(heading), np.sin(heading)
        r = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])
        root = self.root.copy()
        root[:, 0] += heading
        return replace(self, root=root, pelvis=self.pelvis @ r.T, foot_pos=self.foot_pos @ r.T,
                       foot_yaw=self.foot_yaw + heading)


class Track:
    """Builds a :class:`MotionPlan` segment by segment, starting from ``start`` at frame 0.

    Every segment of ``n`` frames ends exactly at its target state on its last frame; transitions
    use minimum-jerk interpolation (zero velocity and acceleration at the keys).
    """

    def __init__(self, fps: float, start: State, contact=(True, True), noise: float = 1.0, geom=None) -> None:
        self.fps = float(fps)
        self.geom = geom  # BodyGeometry: enables rolling about the toe or heel pivots in move()
        self.state = start.copy()
        self._chunks: list[dict] = []
        self._append({f: getattr(start, f)[None] for f in _FIELDS}, np.array([contact], dtype=bool),
                      np.array([noise], dtype=np.float64))

    @property
    def num_frames(self) -> int:
        return sum(len(c["noise"]) for c in self._chunks)

    def frames(self, seconds: float) -> int:
        """Frame count of a segment of ``seconds`` (at least 1)."""
        return max(1, int(round(seconds * self.fps)))

    def _append(self, arrays: dict, contact: np.ndarray, noise: np.ndarray) -> None:
        chunk = {f: np.asarray(arrays[f], dtype=np.float64) for f in _FIELDS}
        chunk["contact"] = contact
        chunk["noise"] = noise
        self._chunks.append(chunk)
        self.state = State(*(chunk[f][-1].copy() for f in _FIELDS))

    def move(self, n: int, target: State, contact=(True, True), noise: float = 1.0,
             lift: tuple[float, float] | None = None) -> None:
        """Minimum-jerk transition from the current state to ``target`` over ``n`` frames.

        ``lift``: per foot (left, right) the height (m) of a ``sin^2`` bump added to the foot's
        path (a step: the foot leaves and reaches the ground with zero vertical speed).
        """
        n = max(1, int(n))
        tau = np.arange(1, n + 1, dtype=np.float64) / n
        s = min_jerk(tau)
        a, b = self.state, target
        arrays = {f: getattr(a, f)[None] + (getattr(b, f) - getattr(a, f))[None] * s.reshape((-1,) + (1,) * getattr(a, f).ndim)
                  for f in _FIELDS}
        if self.geom is not None:
            arrays["foot_pos"] = self._roll(a, b, arrays)
        if lift is not None:
            bump = np.sin(np.pi * tau) ** 2
            arrays["foot_pos"] = arrays["foot_pos"].copy()
            for side in range(2):
                arrays["foot_pos"][:, side, 1] += float(lift[side]) * bump
        self._append(arrays, np.tile(np.asarray(contact, dtype=bool), (n, 1)), np.full(n, float(noise)))

    def _roll(self, a: State, b: State, arrays: dict) -> np.ndarray:
        """Feet whose toe joint (or heel) is at the same place at both ends roll about it: their
        reference points follow the interpolated yaw/pitch about that pivot instead of a straight line."""
        from empose_core.data.motion.skeleton import foot_rotation_np

        g = self.geom
        out = arrays["foot_pos"].copy()
        for side in range(2):
            ra = foot_rotation_np(a.foot_yaw[side], a.foot_pitch[side])
            rb = foot_rotation_np(b.foot_yaw[side], b.foot_pitch[side])
            if np.allclose(ra, rb) and np.allclose(a.foot_pos[side], b.foot_pos[side]):
                continue
            for pivot in (g.toe_rest[side], g.heel_rest[side]):
                off = pivot - g.foot_ref_rest[side]
                pa = a.foot_pos[side] + ra @ off
                pb = b.foot_pos[side] + rb @ off
                if np.linalg.norm(pa - pb) < 1e-6:
                    r = foot_rotation_np(arrays["foot_yaw"][:, side], arrays["foot_pitch"][:, side])
                    out[:, side] = pa[None] - r @ off
                    break
        return out

    def hold(self, n: int, contact=(True, True), noise: float = 1.0) -> None:
        """Keep the current state for ``n`` frames."""
        self.move(n, self.state, contact, noise)

    def keys(self, durations: list[int], states: list[State], contact=(True, True), noise: float = 1.0) -> None:
        """Catmull-Rom through several keys (frame counts ``durations``), C1 and at rest at both ends."""
        n_tot = int(sum(max(1, int(d)) for d in durations))
        times = np.concatenate([[0.0], np.cumsum([max(1, int(d)) for d in durations])]).astype(np.float64)
        t = np.arange(1, n_tot + 1, dtype=np.float64)
        allstates = [self.state] + list(states)
        arrays = {f: interpolate_catmull_rom(times, np.stack([getattr(s, f) for s in allstates]), t) for f in _FIELDS}
        self._append(arrays, np.tile(np.asarray(contact, dtype=bool), (n_tot, 1)), np.full(n_tot, float(noise)))

    def dense(self, arrays: dict, contact: np.ndarray, noise: np.ndarray | float = 1.0) -> None:
        """Append explicit per-frame arrays (every field of :class:`State` with a leading frame axis)."""
        n = len(contact)
        full = {f: np.asarray(arrays[f], dtype=np.float64) if f in arrays
                else np.broadcast_to(getattr(self.state, f), (n,) + getattr(self.state, f).shape) for f in _FIELDS}
        self._append(full, np.asarray(contact, dtype=bool).reshape(n, 2),
                     np.broadcast_to(np.asarray(noise, dtype=np.float64), (n,)).copy())

    def fork(self) -> "Track":
        """A new track that starts at this track's current state (to try a segment before keeping it)."""
        t = Track.__new__(Track)
        t.fps = self.fps
        t.geom = self.geom
        t.state = self.state.copy()
        t._chunks = []
        return t

    def extend(self, other: "Track") -> None:
        """Append the frames of a :meth:`fork` (which must start at this track's current state)."""
        for c in other._chunks:
            self._chunks.append(c)
        if other._chunks:
            self.state = other.state.copy()

    def build(self, info: dict | None = None) -> MotionPlan:
        cat = {k: np.concatenate([c[k] for c in self._chunks], axis=0) for k in self._chunks[0]}
        return MotionPlan(fps=self.fps, info=dict(info or {}), **cat)
