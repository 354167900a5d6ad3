"""The live simulator: procedural motion + virtual EM sensors + noise, as a paced :class:`TrackerDriver`.

A virtual subject (shape and sensor offsets drawn from ``seed``) performs the actions in turn, each
a clip of ``clip_s`` seconds from :func:`empose_core.data.motion.generate_motion` at 60 fps. Sensors are
rendered by :class:`empose_core.sensors.VirtualSensors` (with :func:`random_subject_offsets` when
``offsets``), the noise profile is applied at 60 fps, and the stream is resampled to ``rate``
(positions linear, orientations slerp; :func:`~empose_ros.drivers.base.resample_stream`). Consecutive
clips share the subject and heading and are shifted horizontally so that each starts where the
previous one ended (every clip starts and ends in the T-pose, so the stream is continuous).

The first clip is made in :meth:`SimulatorDriver.open`; the following ones in a background thread while
the current one plays (at most one ahead). With ``loop`` the list of actions repeats (the clips are
kept and replayed, shifted again); without, :class:`EndOfStream` follows the last clip.

Frames: SMPL axes (y up, the subject faces +z at heading 0, +x = its left), ground at y = 0, metres.
"""
from __future__ import annotations

import threading
from dataclasses import dataclass

import numpy as np
import torch

from empose_core.errors import InputError
from empose_ros.drivers.base import DriverFrame, DriverInfo, EndOfStream, TrackerDriver, resample_stream

GENERATION_FPS = 60.0
DEFAULT_RATE_HZ = 120.0
MAX_RATE_HZ = 240.0


@dataclass
class _Clip:
    positions: np.ndarray   # (T, S, 3)
    quaternions: np.ndarray  # (T, S, 4)
    valid: np.ndarray       # (T, S)
    action: str


class SimulatorDriver(TrackerDriver):
    """Simulated EM trackers (module docstring).

    Args:
        sensors: sensor set ('12', '6' or names).
        rate: output rate in Hz (0 = 120; at most 240).
        actions: actions in turn (``empose_core.data.motion.ACTION_NAMES``), a list or comma-separated string.
        clip_s: seconds per clip (>= 4).
        seed: non-negative int: subject, offsets, motion and noise.
        noise: noise profile name (``empose_core.sensors.noise``), e.g. 'none', 'default'.
        offsets: draw random subject offsets (else sensors sit on the skin).
        loop: repeat the actions forever.
        background: make the following clips in a background thread (else when needed).

    Raises:
        InputError: unknown action, noise profile or sensor, or a rate outside (0, 240].
    """

    def __init__(self, sensors: str = "12", rate: float = 0.0, actions: str | list[str] = "arms,walking",
                 clip_s: float = 10.0, seed: int = 0, noise: str = "default", offsets: bool = True,
                 loop: bool = True, background: bool = True) -> None:
        from empose_core.data.motion import ACTION_NAMES
        from empose_core.sensors import get_sensor_set
        from empose_core.sensors.noise import make_noise

        self.sensor_set = get_sensor_set(sensors, what="sensors")
        self.rate = float(rate) if rate else DEFAULT_RATE_HZ
        if not 0 < self.rate <= MAX_RATE_HZ:
            raise InputError(f"simulator rate {rate!r} Hz: expected (0, {MAX_RATE_HZ:g}]")
        acts = [a.strip() for a in actions.split(",")] if isinstance(actions, str) else list(actions)
        acts = [a for a in acts if a]
        bad = [a for a in acts if a not in ACTION_NAMES]
        if not acts or bad:
            raise InputError(f"simulator actions {bad or acts!r}: expected some of {list(ACTION_NAMES)}")
        self.actions = acts
        if not clip_s >= 4.0:
            raise InputError(f"simulator clip_s {clip_s!r}: expected at least 4 s")
        self.clip_s = float(clip_s)
        self.seed = int(seed)
        self.noise_name = noise
        self.noise = make_noise(noise)
        self.offsets = bool(offsets)
        self.loop = bool(loop)
        self.background = bool(background)
        self._clips: list[_Clip] = []
        self._current: _Clip | None = None
        self._index = 0           # clip index (over the whole stream)
        self._t = 0               # frame within the current clip
        self._shift = np.zeros(3)
        self._thread: threading.Thread | None = None
        self._error: BaseException | None = None
        self._lock = threading.Lock()
        self._closed = False

    # -- setup ------------------------------------------------------------------------------------------
    def open(self) -> DriverInfo:
        from empose_core.bodymodel import default_body_model
        from empose_core.sensors import VirtualSensors, random_subject_offsets

        self._bm = default_body_model(num_betas=10)
        self._vs = VirtualSensors(self._bm, self.sensor_set)
        self._subject_offsets = (random_subject_offsets(self.seed, names=self.sensor_set.names)
                                 if self.offsets else None)
        rng = np.random.default_rng(np.random.SeedSequence([self.seed, 7]))
        self._betas = np.clip(rng.standard_normal(10), -2.0, 2.0)
        self._heading = float(rng.uniform(-np.pi, np.pi))
        self._gen = torch.Generator().manual_seed(self.seed)
        self._clips.append(self._make_clip(0))
        self._start_clip(0)
        self._prefetch()
        desc = (f"simulator: {', '.join(self.actions)} ({self.clip_s:g} s clips), {len(self.sensor_set)} sensors, "
                f"noise '{self.noise_name}', {self.rate:g} Hz")
        return DriverInfo(self.sensor_set.names, self.rate, paced=True, description=desc)

    def _make_clip(self, k: int) -> _Clip:
        from empose_core.data.motion import generate_motion
        from empose_core.rotations import matrix_to_quaternion

        action = self.actions[k % len(self.actions)]
        clip = generate_motion(action, duration_s=self.clip_s, fps=GENERATION_FPS, seed=self.seed * 1000 + k,
                               betas=self._betas, body_model=self._bm, heading=self._heading, mirror=False)
        pose = torch.from_numpy(clip.poses)[None]
        trans = torch.from_numpy(clip.trans)[None]
        betas = torch.from_numpy(clip.betas)[None]
        with torch.no_grad():
            meas = self._vs.measurements(pose, betas, trans, offsets=self._subject_offsets)
            meas = self.noise(meas, self._gen, GENERATION_FPS)
            quats = matrix_to_quaternion(meas.rotations[0].double())
        pos, q, ok = resample_stream(meas.positions[0], quats, meas.mask[0], GENERATION_FPS, self.rate)
        return _Clip(pos, q, ok, action)

    def _background(self, k: int) -> None:
        try:
            clip = self._make_clip(k)
            with self._lock:
                self._clips.append(clip)
        except BaseException as exc:  # reported on the reading thread
            self._error = exc

    def _prefetch(self) -> None:
        nxt = len(self._clips)
        if nxt >= len(self.actions) or self._closed:
            return  # every action made once: replayed from the cache
        if self._thread is not None and self._thread.is_alive():
            return
        if self.background:
            self._thread = threading.Thread(target=self._background, args=(nxt,), daemon=True,
                                            name="empose-simulator")
            self._thread.start()

    def _start_clip(self, k: int) -> None:
        clip = self._clips[k % len(self.actions)]
        if self._current is not None:
            # continue where the previous clip ended: shift the new clip horizontally (x, z)
            last = self._current.positions[-1] + self._shift
            first = clip.positions[0]
            ok = self._current.valid[-1] & clip.valid[0]
            ref = ok.nonzero()[0]
            i = int(ref[0]) if ref.size else 0
            self._shift = np.array([last[i, 0] - first[i, 0], 0.0, last[i, 2] - first[i, 2]])
        self._current = clip
        self._index = k
        self._t = 0

    def _next_clip(self) -> None:
        k = self._index + 1
        if k >= len(self.actions) and not self.loop:
            raise EndOfStream(f"simulator: all {len(self.actions)} clips played")
        slot = k % len(self.actions)
        if slot >= len(self._clips):
            if self._thread is not None:
                self._thread.join()
            if self._error is not None:
                raise self._error
            if slot >= len(self._clips):
                self._clips.append(self._make_clip(slot))
        self._start_clip(k)
        self._prefetch()

    # -- reading ----------------------------------------------------------------------------------------
    def read_frame(self) -> DriverFrame | None:
        if self._current is None:
            raise InputError("SimulatorDriver.read_frame: call open() first")
        if self._t >= self._current.positions.shape[0]:
            self._next_clip()
        c = self._current
        t = self._t
        self._t += 1
        return DriverFrame(positions=c.positions[t] + self._shift, quaternions=c.quaternions[t].copy(),
                           valid=c.valid[t].copy())

    @property
    def current_action(self) -> str | None:
        """The action of the clip being played."""
        return self._current.action if self._current is not None else None

    def close(self) -> None:
        self._closed = True
        if self._thread is not None:
            self._thread.join(timeout=30.0)
