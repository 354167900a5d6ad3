"""Synthetic EM-POSE-like data sets, written in exactly the layout of the real EM-POSE files.

Every empose tool that reads the real data (:class:`~empose_core.data.empose_format.EmposeDataset`)
reads a simulated folder the same way::

    out/<subject>_<action>_M_clean.npz        subjects 9001 .. 900(N-K)
    out/<subject>_offsets.npz
    out/hold_out/<subject>_<action>_M_clean.npz   the last K subjects (``hold_out=K``)
    out/hold_out/<subject>_offsets.npz

What is simulated, per subject ``i`` (0-based) of ``N``:

* **id**: ``f"{9001 + i}"``, four digits like the real ids (``0402`` ... ``0715``, recording dates);
  ``9xxx`` can never be a date, so synthetic and real subjects cannot be confused. At most 999.
* **shape**: one ``betas`` (10,) for all of the subject's actions, ``N(0, 1)`` per component
  (the default body model's components are unit-variance PCA coefficients) clipped to +-2.5.
* **offsets**: one ``random_subject_offsets(subject seed, subject)``, written as
  ``<subject>_offsets.npz``; ``vertex_ids`` are the site vertices of the body model actually
  used (the SMPL-H reference ids on an SMPL-topology model).

and per action:

1. motion from ``generate_motion(action, duration, fps, motion seed, betas, body_model)``;
2. the 12 virtual sensors of the GT body with the subject's offsets: rotation ``r`` and, by default
   (``offset_draw='sequence'``, supplement 2.2 / the reference ``offset_noise_level 0``), one
   translation ``t ~ N(mean, cov)`` per sequence, constant over its frames. The file stores the
   subject's *mean* ``t`` (``offset_means``), as the real files do;
3. the sensor set: for ``sensor_set='6'`` only the six sensors of ``S_CONFIG_6`` are "worn": the
   noise is applied to those, and the other six columns are masked invalid (mask False, zeros);
   the files always hold 12 columns like the real data;
4. the noise (``make_noise(noise)``, a seeded ``torch.Generator``), which also sets the masks;
5. ``write_sequence`` as ``<subject>_<action>_M_clean.npz`` with the GT ``smpl_poses`` (F, 66),
   ``smpl_shape`` (10,), ``smpl_trans`` (F, 3), the offsets fields, the masks and ``fps``.

**Seeds.** Every random stream comes from ``numpy.random.SeedSequence([seed, i, stream, a])``
where ``i`` is the subject index, ``a`` the action's index in ``CANONICAL_ACTIONS`` and
``stream`` names the use (shape, offsets, motion, offset draw, noise). A subject's data therefore
does not depend on which other actions or how many other subjects are simulated (but durations
and fps change the motion).

**Reproducibility.** The same arguments on the same machine and torch version give byte-identical
files: numpy stamps each zip member with the current time, so after writing, the timestamps in
every archive are patched to 1980-01-01 00:00 (:func:`normalise_npz_timestamps`; arrays and
compression are untouched). Across machines only the arrays are expected to agree (to float32 rounding).

**Default size.** ``minutes_per_action=None`` uses the EM-POSE test set (supplement Table 9:
36.8 min over 5 subjects) per subject, scaled by :data:`DEFAULT_SIZE_SCALE` = 0.4, with at least
:data:`DEFAULT_MIN_SECONDS` = 10 s per action (jumping jacks need it), i.e.
:data:`DEFAULT_MINUTES_PER_ACTION` (3.0 min per subject, 0.34 min per action on average).

Frames and units: SMPL frame (y up, facing +z, +x = the subject's left), metres, radians, seconds.
"""
from __future__ import annotations

import os
import sys
import struct
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, Mapping, Sequence

import numpy as np
import torch

from empose_core.data.empose_format import (CANONICAL_ACTIONS, CLEAN_SUFFIX, HOLD_OUT_DIR, NUM_SENSORS,
                                            OFFSETS_SUFFIX, EmposeSequence, write_offsets, write_sequence)
from empose_core.errors import InputError
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.offsets import SubjectOffsets, random_subject_offsets, sample_translations
from empose_core.sensors.sets import SENSOR_NAMES, get_sensor_set

if TYPE_CHECKING:
    from empose_core.bodymodel import BodyModel

__all__ = [
    "TABLE9_FRAMES", "TABLE9_MINUTES", "TABLE9_SUBJECTS", "DEFAULT_SIZE_SCALE", "DEFAULT_MIN_SECONDS",
    "DEFAULT_MINUTES_PER_ACTION", "OFFSET_DRAWS", "SUBJECT_ID_BASE", "subject_id",
    "default_minutes_per_action", "resolve_minutes_per_action", "SimulatedSequence", "SimulationReport", "simulate_subject",
    "simulate_dataset", "check_output_dir", "normalise_npz_timestamps",
]

#: Frames of each action in the EM-POSE test set, all 5 subjects together (supplement Table 9).
TABLE9_FRAMES: dict[str, int] = {
    "arms": 14109, "arms_fast": 7169, "calibration": 3709, "head_and_shoulders": 9498,
    "jumping_jacks": 1957, "lower_body": 7305, "lunges": 4714, "sitting": 9362, "walking": 8391,
}
#: The same in minutes: 66,214 frames are 36.8 min in Table 9, i.e. the table counts at 30 fps.
TABLE9_MINUTES: dict[str, float] = {a: f / 30.0 / 60.0 for a, f in TABLE9_FRAMES.items()}
TABLE9_SUBJECTS = 5
#: Default simulated size relative to one real subject (keeps ``empose simulate`` fast).
DEFAULT_SIZE_SCALE = 0.4
#: Shortest default clip (s): the motion generator needs about 10 s for one set of 3 jumping jacks
#: between the T-poses at the start and end (a 6.5 or 8 s clip has no jump at all).
DEFAULT_MIN_SECONDS = 10.0
#: Default minutes per action and subject: Table 9 / 5 subjects x DEFAULT_SIZE_SCALE, at least
#: DEFAULT_MIN_SECONDS (this raises jumping_jacks 5.2 s -> 10 s and calibration 9.9 s -> 10 s).
DEFAULT_MINUTES_PER_ACTION: dict[str, float] = {
    a: max(m / TABLE9_SUBJECTS * DEFAULT_SIZE_SCALE, DEFAULT_MIN_SECONDS / 60.0)
    for a, m in TABLE9_MINUTES.items()}
#: How the per-sequence translational offset is chosen (reference offset_noise_level 0 / -1 / 1).
OFFSET_DRAWS = ("sequence", "mean", "frame")
#: Subject ``i`` (0-based) is ``str(SUBJECT_ID_BASE + i)``.
SUBJECT_ID_BASE = 9001
MAX_SUBJECTS = 999

# stream ids for SeedSequence
_S_SHAPE, _S_OFFSETS, _S_MOTION, _S_DRAW, _S_NOISE = 1, 2, 3, 4, 5
_DOS_DATE_1980 = (0 << 9) | (1 << 5) | 1  # 1980-01-01 as a DOS date (time 00:00:00 = 0)


def subject_id(index: int) -> str:
    """Four-digit id of synthetic subject ``index`` (0-based): 0 -> ``'9001'``."""
    if isinstance(index, bool) or not isinstance(index, int) or not 0 <= index < MAX_SUBJECTS:
        raise InputError(f"subject index must be an integer in [0, {MAX_SUBJECTS}), got {index!r}")
    return f"{SUBJECT_ID_BASE + index:04d}"


def _seed(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([int(seed), *map(int, keys)]).generate_state(1, np.uint32)[0])


def _generator(seed: int, *keys: int) -> torch.Generator:
    g = torch.Generator(device="cpu")
    g.manual_seed(_seed(seed, *keys))
    return g


def default_minutes_per_action(actions: Sequence[str] | None = None) -> dict[str, float]:
    """The default size: minutes per action for one subject (see :data:`DEFAULT_MINUTES_PER_ACTION`)."""
    acts = CANONICAL_ACTIONS if actions is None else tuple(actions)
    return {a: DEFAULT_MINUTES_PER_ACTION[a] for a in acts}


def _check_actions(actions: Sequence[str] | None) -> tuple[str, ...]:
    if actions is None:
        return CANONICAL_ACTIONS
    if isinstance(actions, str):
        actions = [a for a in actions.split(",") if a.strip()]
    acts = tuple(a.strip() for a in actions)
    if not acts:
        raise InputError(f"actions: no action given; valid actions: {list(CANONICAL_ACTIONS)}")
    for a in acts:
        if a not in CANONICAL_ACTIONS:
            raise InputError(f"actions: unknown action {a!r}; valid actions: {list(CANONICAL_ACTIONS)}")
    if len(set(acts)) != len(acts):
        raise InputError(f"actions: {list(acts)} lists an action twice")
    return acts


def _positive_minutes(name: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
        raise InputError(f"minutes_per_action: {name} must be a positive number of minutes, got {v!r}")
    return float(v)


def resolve_minutes_per_action(actions: Sequence[str], minutes_per_action: float | Mapping[str, float] | None
                               ) -> dict[str, float]:
    """Minutes per action (for one subject).

    ``None`` -> :data:`DEFAULT_MINUTES_PER_ACTION`; a number -> that for every action; a mapping ->
    its values, actions it does not name get the default. Raises InputError for non-positive values
    or unknown action names.
    """
    if minutes_per_action is None:
        return default_minutes_per_action(actions)
    if isinstance(minutes_per_action, Mapping):
        unknown = [a for a in minutes_per_action if a not in CANONICAL_ACTIONS]
        if unknown:
            raise InputError(f"minutes_per_action: unknown action(s) {unknown}; valid actions: "
                             f"{list(CANONICAL_ACTIONS)}")
        return {a: _positive_minutes(a, minutes_per_action[a]) if a in minutes_per_action
                else DEFAULT_MINUTES_PER_ACTION[a] for a in actions}
    m = _positive_minutes("the value", minutes_per_action)
    return {a: m for a in actions}


@dataclass(frozen=True)
class SimulatedSequence:
    """One written sequence file."""

    path: Path
    id: str
    subject: str
    action: str
    num_frames: int
    fps: float
    hold_out: bool

    @property
    def seconds(self) -> float:
        return self.num_frames / self.fps


@dataclass(frozen=True)
class SimulationReport:
    """What :func:`simulate_dataset` wrote.

    Attributes:
        out_dir: the data set folder.
        subjects: all subject ids, in order; hold_out_subjects: the last K of them (in ``hold_out/``).
        actions: the simulated actions.
        sequences: every written sequence file.
        offsets_files: every written ``<subject>_offsets.npz``.
        fps: frame rate (Hz); seed, sensor_set ('12' or '6'), noise (the spec given).
        minutes_per_action: the requested minutes per action and subject.
    """

    out_dir: Path
    subjects: tuple[str, ...]
    hold_out_subjects: tuple[str, ...]
    actions: tuple[str, ...]
    sequences: tuple[SimulatedSequence, ...]
    offsets_files: tuple[Path, ...]
    fps: float
    seed: int
    sensor_set: str
    noise: Any
    minutes_per_action: dict[str, float] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        return sum(s.num_frames for s in self.sequences)

    @property
    def minutes(self) -> float:
        return sum(s.seconds for s in self.sequences) / 60.0

    def summary(self) -> str:
        """A few human-readable lines: what was written where."""
        n_ho = len(self.hold_out_subjects)
        lines = [f"wrote {len(self.sequences)} sequences ({self.num_frames} frames, "
                 f"{self.minutes:.1f} min at {self.fps:g} fps) and {len(self.offsets_files)} offsets files "
                 f"to {self.out_dir}",
                 f"  subjects: {', '.join(self.subjects[:len(self.subjects) - n_ho]) or '-'}"
                 + (f"; hold-out ({HOLD_OUT_DIR}/): {', '.join(self.hold_out_subjects)}" if n_ho else ""),
                 f"  sensors: {self.sensor_set}, noise: {self.noise}, seed: {self.seed}"]
        for a in self.actions:
            seqs = [s for s in self.sequences if s.action == a]
            lines.append(f"  {a:<19} {len(seqs)} x {np.mean([s.seconds for s in seqs]):6.1f} s "
                         f"({sum(s.num_frames for s in seqs)} frames)")
        return "\n".join(lines)


def normalise_npz_timestamps(path: str | os.PathLike) -> None:
    """Set every member's timestamp in a zip/npz to 1980-01-01 00:00, in place (byte-reproducible).

    Only the DOS time/date fields of the local headers and central directory entries are patched;
    names, data and compression stay as written. Raises InputError if ``path`` is not a zip file
    with such headers.
    """
    p = Path(path)
    with zipfile.ZipFile(p) as zf:
        locals_ = [info.header_offset for info in zf.infolist()]
        count = len(locals_)
        start_dir = zf.start_dir  # offset of the central directory
    stamp = struct.pack("<HH", 0, _DOS_DATE_1980)
    with open(p, "r+b") as f:
        for off in locals_:
            f.seek(off)
            if f.read(4) != b"PK\x03\x04":
                raise InputError(f"{p}: zip local header not found at offset {off}")
            f.seek(off + 10)
            f.write(stamp)
        off = start_dir
        for _ in range(count):
            f.seek(off)
            head = f.read(46)
            if head[:4] != b"PK\x01\x02":
                raise InputError(f"{p}: zip central directory entry not found at offset {off}")
            f.seek(off + 12)
            f.write(stamp)
            n, m, k = struct.unpack("<HHH", head[28:34])
            off += 46 + n + m + k


def _is_ours(f: Path) -> bool:
    return f.is_file() and (f.name.endswith(CLEAN_SUFFIX) or f.name.endswith(OFFSETS_SUFFIX))


def check_output_dir(out_dir: str | os.PathLike, force: bool = False) -> Path:
    """Make sure ``out_dir`` can receive a data set; returns it as a Path (created if missing).

    An existing non-empty folder is refused unless ``force``; with ``force`` the data set files a
    previous run left (``*_clean.npz``, ``*_offsets.npz`` in the folder and in ``hold_out/``) are
    deleted so no stale subject survives, and any other file is kept.

    Raises:
        InputError: ``out_dir`` is a file, or a non-empty folder without ``force``.
    """
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise InputError(f"--out {p}: exists and is not a folder")
    if p.is_dir():
        content = sorted(q.name for q in p.iterdir())
        if content and not force:
            shown = ", ".join(content[:3]) + (", ..." if len(content) > 3 else "")
            raise InputError(f"--out {p}: folder is not empty ({shown}); use --force to overwrite")
        for folder in (p, p / HOLD_OUT_DIR):
            if folder.is_dir():
                for f in folder.iterdir():
                    if _is_ours(f):
                        f.unlink()
    p.mkdir(parents=True, exist_ok=True)
    return p


def _subject_betas(seed: int, index: int, num_betas: int = 10) -> torch.Tensor:
    g = _generator(seed, index, _S_SHAPE)
    return torch.randn(num_betas, generator=g, dtype=torch.float64).clamp(-2.5, 2.5).to(torch.float32)


def _subject_offsets(seed: int, index: int, subject: str, site_ids: Sequence[int]) -> SubjectOffsets:
    o = random_subject_offsets(_seed(seed, index, _S_OFFSETS), subject)
    return SubjectOffsets(o.means, o.covs, o.r, torch.as_tensor(list(site_ids), dtype=torch.long),
                          subject, o.names)


def _sensor_stream(vs_all, offsets: SubjectOffsets, pose: torch.Tensor, betas: torch.Tensor,
                   trans: torch.Tensor, offset_draw: str, draw_gen: torch.Generator) -> SensorMeasurements:
    t_len = pose.shape[0]
    if offset_draw == "mean":
        t = offsets.means[None]
    elif offset_draw == "sequence":
        t = sample_translations(offsets, draw_gen, per="sequence", shape=())[None]  # (1, S, 3)
    else:
        t = sample_translations(offsets, draw_gen, per="frame", shape=(1, t_len))  # (1, T, S, 3)
    dt = vs_all.body_model.dtype
    with torch.no_grad():
        m = vs_all.measurements(pose[None].to(dt), betas.to(dt), trans[None].to(dt),
                                (t.to(dt), offsets.r.to(dt)[None]))
    return SensorMeasurements(m.positions[0], m.rotations[0], m.mask[0], m.names)


def simulate_subject(out_dir: str | os.PathLike, index: int, seed: int = 0,
                     actions: Sequence[str] | None = None,
                     minutes_per_action: float | Mapping[str, float] | None = None,
                     sensor_set: str = "12", noise: Any = "default", fps: float = 60.0,
                     hold_out: bool = False, offset_draw: str = "sequence",
                     body_model: "BodyModel | None" = None,
                     progress: Callable[[SimulatedSequence], None] | None = None,
                     _ctx: dict | None = None) -> tuple[list[SimulatedSequence], Path]:
    """Simulate and write one subject (all its actions and its offsets file).

    Args:
        out_dir: the data set root; a hold-out subject goes to ``out_dir/hold_out/``.
        index: subject index (0-based); the id is :func:`subject_id` ``(index)``.
        seed: the data set seed (see the module docstring for how streams are derived).
        actions: canonical action names (default all nine, :data:`CANONICAL_ACTIONS`).
        minutes_per_action: see :func:`resolve_minutes_per_action`.
        sensor_set: ``'12'`` or ``'6'`` (the worn sensors; files always hold 12 columns).
        noise: a noise spec for :func:`empose_core.sensors.noise.make_noise` (e.g. a profile name
            of ``noise_profile_names()``: 'none', 'paper', 'default', ...).
        fps: frame rate of the written files, Hz.
        hold_out: write into ``hold_out/``.
        offset_draw: ``'sequence'`` (one t ~ N(mean, cov) per sequence, default), ``'mean'`` (t = the
            mean: sensors exactly at the stored offsets) or ``'frame'`` (a new draw every frame).
        body_model: default ``default_body_model(10)``.
        progress: called with each :class:`SimulatedSequence` after it is written.

    Unlike :func:`simulate_dataset` this neither checks ``out_dir`` nor changes torch's thread
    count.

    Returns:
        (the written sequences, the offsets file path).
    """
    from empose_core.data.motion import generate_motion

    ctx = _ctx if _ctx is not None else _context(actions, minutes_per_action, sensor_set, noise, fps,
                                                 offset_draw, body_model)
    subject = subject_id(index)
    folder = Path(out_dir) / HOLD_OUT_DIR if hold_out else Path(out_dir)
    folder.mkdir(parents=True, exist_ok=True)
    bm, vs_all, worn = ctx["body_model"], ctx["sensors"], ctx["worn"]
    betas = _subject_betas(seed, index, 10)
    offsets = _subject_offsets(seed, index, subject, vs_all.sites.vertex_ids)
    off_path = write_offsets(folder / f"{subject}{OFFSETS_SUFFIX}", offsets)
    normalise_npz_timestamps(off_path)
    written: list[SimulatedSequence] = []
    for action in ctx["actions"]:
        a = CANONICAL_ACTIONS.index(action)
        seconds = 60.0 * ctx["minutes"][action]
        clip = generate_motion(action, duration_s=seconds, fps=ctx["fps"],
                               seed=_seed(seed, index, _S_MOTION, a), betas=betas, body_model=bm)
        pose = torch.as_tensor(clip.poses, dtype=torch.float32)
        trans = torch.as_tensor(clip.trans, dtype=torch.float32)
        t_len = pose.shape[0]
        if pose.shape != (t_len, 22, 3) or trans.shape != (t_len, 3) or t_len < 1:
            raise InputError(f"generate_motion({action!r}) returned poses {tuple(pose.shape)} and trans "
                             f"{tuple(trans.shape)}; expected (T, 22, 3) and (T, 3)")
        meas = _sensor_stream(vs_all, offsets, pose, betas, trans, ctx["offset_draw"],
                              _generator(seed, index, _S_DRAW, a))
        sub = meas.select(worn)
        noisy = ctx["noise_model"](sub, _generator(seed, index, _S_NOISE, a), ctx["fps"])
        idx = torch.tensor([SENSOR_NAMES.index(n) for n in worn], dtype=torch.long)
        pos = torch.zeros(t_len, NUM_SENSORS, 3)
        rot = torch.zeros(t_len, NUM_SENSORS, 3, 3)
        mask = torch.zeros(t_len, NUM_SENSORS, dtype=torch.bool)
        pos[:, idx] = noisy.positions.float()
        rot[:, idx] = noisy.rotations.float()
        mask[:, idx] = noisy.mask
        seq_id = f"{subject}_{action}_M"
        seq = EmposeSequence(
            id=seq_id, subject=subject, action=action, sensor_pos=pos, sensor_oris=rot, sensor_masks=mask,
            smpl_poses=pose.reshape(t_len, 66), smpl_shape=betas.float(), smpl_trans=trans,
            offset_means=offsets.means.float(), offset_covs=offsets.covs.float(), offset_r=offsets.r.float(),
            fps=ctx["fps"])
        path = write_sequence(folder / f"{seq_id}{CLEAN_SUFFIX}", seq)
        normalise_npz_timestamps(path)
        info = SimulatedSequence(path, seq_id, subject, action, t_len, ctx["fps"], hold_out)
        written.append(info)
        if progress is not None:
            progress(info)
    return written, off_path


def _context(actions, minutes_per_action, sensor_set, noise, fps, offset_draw, body_model) -> dict:
    """Validate the arguments and build what every subject shares (body model, sensors, noise)."""
    from empose_core.sensors.noise import make_noise
    from empose_core.sensors.virtual import VirtualSensors

    acts = _check_actions(actions)
    minutes = resolve_minutes_per_action(acts, minutes_per_action)
    if str(sensor_set) not in ("12", "6"):
        raise InputError(f"sensor_set: must be '12' or '6', got {sensor_set!r}")
    if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not np.isfinite(fps) or fps <= 0:
        raise InputError(f"fps: must be a positive number of frames per second, got {fps!r}")
    if offset_draw not in OFFSET_DRAWS:
        raise InputError(f"offset_draw: must be one of {list(OFFSET_DRAWS)}, got {offset_draw!r}")
    noise_model = make_noise(noise)
    if body_model is None:
        from empose_core.bodymodel import default_body_model
        body_model = default_body_model(10)
    if body_model.num_betas < 10:
        raise InputError(f"body_model: needs at least 10 shape components, has {body_model.num_betas}")
    from empose_core.data.motion import MIN_DURATION_S
    for a in acts:
        if 60.0 * minutes[a] < MIN_DURATION_S:
            raise InputError(f"minutes_per_action: {minutes[a]:g} min of {a!r} is shorter than the motion "
                             f"generator's minimum clip of {MIN_DURATION_S:g} s")
    return {"actions": acts, "minutes": minutes, "fps": float(fps), "offset_draw": offset_draw,
            "noise_model": noise_model, "body_model": body_model,
            "sensors": VirtualSensors(body_model, "12"),
            "worn": get_sensor_set(str(sensor_set)).names, "sensor_set": str(sensor_set)}


def _stderr_progress(total: int) -> Callable[[SimulatedSequence], None]:
    done = [0]

    def report(info: SimulatedSequence) -> None:
        done[0] += 1
        print(f"[{done[0]}/{total}] {info.path.name} ({info.num_frames} frames)", file=sys.stderr)
    return report


def simulate_dataset(out_dir: str | os.PathLike, subjects: int = 2, seed: int = 0,
                     actions: Sequence[str] | None = None,
                     minutes_per_action: float | Mapping[str, float] | None = None,
                     sensor_set: str = "12", noise: Any = "default", hold_out: int = 0,
                     fps: float = 60.0, progress: bool | Callable[[SimulatedSequence], None] = True,
                     offset_draw: str = "sequence", body_model: "BodyModel | None" = None,
                     force: bool = False, num_threads: int | None = 1) -> SimulationReport:
    """Write a synthetic data set in the EM-POSE layout (see the module docstring).

    Args:
        out_dir: the data set folder; must be missing or empty unless ``force`` (see
            :func:`check_output_dir`).
        subjects: number of subjects N (1..999), ids ``9001`` ...
        seed: data set seed; the same arguments give byte-identical files.
        actions: canonical action names (default all nine).
        minutes_per_action: None (the Table 9 proportional default), minutes for every action, or
            ``{action: minutes}``.
        sensor_set: ``'12'`` or ``'6'`` (with 6 the other sensors are masked invalid).
        noise: noise spec / profile name (``noise_profile_names()``), default ``'default'``.
        hold_out: K, the last K subjects go to ``out_dir/hold_out/`` (0 <= K <= N).
        fps: frame rate, Hz (the real clean files are about 30 Hz; training data is 60 Hz).
        progress: True (one line per written file on stderr), False (silent) or a callable given
            each :class:`SimulatedSequence`.
        offset_draw: see :func:`simulate_subject`.
        body_model: default ``default_body_model(10)``.
        force: allow a non-empty ``out_dir`` (its data set files are replaced).
        num_threads: torch intra-op threads while simulating (restored afterwards); None = leave
            as is. Default 1: the work is many small tensor ops, where more threads only add
            synchronisation (measured on a busy 2-core machine: 3 s with 1 thread, 23 s with 2
            per default-sized subject). The files do not depend on it.

    Returns:
        :class:`SimulationReport`.

    Raises:
        InputError: bad counts, unknown action or noise names, a non-empty folder without force.
    """
    for name, v, lo, hi in (("subjects", subjects, 1, MAX_SUBJECTS), ("hold_out", hold_out, 0, subjects)):
        if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
            raise InputError(f"{name}: must be an integer in [{lo}, {hi}], got {v!r}")
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise InputError(f"seed: must be a non-negative integer, got {seed!r}")
    if num_threads is not None and (isinstance(num_threads, bool) or not isinstance(num_threads, int)
                                    or num_threads < 1):
        raise InputError(f"num_threads: must be a positive integer or None, got {num_threads!r}")
    ctx = _context(actions, minutes_per_action, sensor_set, noise, fps, offset_draw, body_model)
    root = check_output_dir(out_dir, force)
    prev_threads = torch.get_num_threads()
    if num_threads is not None:
        torch.set_num_threads(num_threads)
    try:
        return _simulate_all(root, subjects, seed, hold_out, progress, ctx, noise)
    finally:
        torch.set_num_threads(prev_threads)


def _simulate_all(root: Path, subjects: int, seed: int, hold_out: int, progress: Any, ctx: dict,
                  noise: Any) -> SimulationReport:
    total = subjects * len(ctx["actions"])
    cb = _stderr_progress(total) if progress is True else (progress or None)
    seqs: list[SimulatedSequence] = []
    offs: list[Path] = []
    ids = tuple(subject_id(i) for i in range(subjects))
    for i in range(subjects):
        s, o = simulate_subject(root, i, seed, hold_out=i >= subjects - hold_out, progress=cb, _ctx=ctx)
        seqs += s
        offs.append(o)
    return SimulationReport(root, ids, ids[subjects - hold_out:], ctx["actions"], tuple(seqs), tuple(offs),
                            ctx["fps"], seed, ctx["sensor_set"], noise, dict(ctx["minutes"]))
