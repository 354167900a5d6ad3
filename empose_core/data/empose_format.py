"""The real EM-POSE data files: ``<subject>_<action>_M_clean.npz`` sequences and ``<subject>_offsets.npz``.

Read unchanged from the released dataset (reference-spec 1.2) and written in the same layout, so
that our own recordings and synthetic test files can be evaluated by any tool that reads the
real ones. Exact keys, shapes and units: ``docs/data-formats.md``.

Layout of a dataset folder (``$EM_DATA_REAL``)::

    root/<subject>_<action>_M_clean.npz      subjects 0402, 0526, 0612, 0714
    root/<subject>_offsets.npz
    root/hold_out/0715_<action>_M_clean.npz  the hold-out subject
    root/hold_out/0715_offsets.npz           (if it is there; it may sit in root instead)

Frames and units: positions in metres, rotations as matrices whose columns are the sensor axes
in world coordinates (column 2 = the sensor "normal"); sensors and the SMPL ground truth share one
world frame (which axis is up in the real files is not stated by the reference [VERIFY]). The
12 sensors are in the reference order ``SENSOR_SET_12.names``.

Frame rate: the real clean files do not store one. They are at about 30 Hz (reference-spec 1.2,
derived from the supplement's frame counts; unverified), see :data:`REAL_DATA_FPS_ESTIMATE`. Our
writer adds an optional 0-d ``fps`` key, which the reader returns as ``EmposeSequence.fps``.

Decisions (documented, tested):

* Sensor readings that are NaN/inf under a **True** mask are, by default (``nan_readings="mask"``),
  marked invalid (mask set False, values set to 0) and counted in ``num_nan_readings`` (with a
  warning); ``nan_readings="error"`` raises :class:`DataFileError` instead. Non-finite values under
  a False mask are allowed and replaced by 0; finite values under a False mask are kept as in the
  file (so a read -> write -> read round trip is exact). NaN/inf in the ground truth
  (``smpl_*``, ``offset_*``) is always an error.
* ``id``: a 0-d unicode (or bytes) array. If it is missing, or stored as a pickled object array
  (we never load pickles), the id is derived from the file name (``0402_arms_M_clean.npz`` ->
  ``0402_arms_M``).
* Float arrays are returned as float32 torch tensors, masks as bool.
"""
from __future__ import annotations

import os
import re
import tempfile
import warnings
import zipfile
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterator

import numpy as np
import torch

from empose_core.errors import DataFileError, InputError
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.offsets import SubjectOffsets
from empose_core.sensors.sets import SENSOR_SET_12
from empose_core.sensors.sites import SMPLH_SITE_VERTEX_IDS

__all__ = [
    "REAL_DATA_FPS_ESTIMATE", "NUM_SENSORS", "CANONICAL_ACTIONS", "ACTION_ALIASES",
    "canonical_action", "parse_sequence_name", "SequenceName", "EmposeSequence", "read_sequence",
    "write_sequence", "read_offsets", "write_offsets", "EmposeEntry", "EmposeDataset",
    "CLEAN_SUFFIX", "OFFSETS_SUFFIX", "HOLD_OUT_DIR",
]

#: Approximate frame rate (Hz) of the released ``*_clean.npz`` files (not stored in them).
REAL_DATA_FPS_ESTIMATE = 30.0
NUM_SENSORS = 12
CLEAN_SUFFIX = "_clean.npz"
OFFSETS_SUFFIX = "_offsets.npz"
HOLD_OUT_DIR = "hold_out"

#: The nine action types recorded for every subject (reference-spec 1.2).
CANONICAL_ACTIONS: tuple[str, ...] = (
    "arms", "arms_fast", "calibration", "head_and_shoulders", "jumping_jacks", "lower_body",
    "lunges", "sitting", "walking")

#: Action names as they appear in the real file names -> canonical action. The file names vary by
#: subject (README of the reference: ``0526_arm_M``, ``0612_fast_arms_M``,
#: ``0714_fast_arm_motions_M``, ``0402_lunges_flooring_M``, ``0714_lunges_M``).
ACTION_ALIASES: dict[str, str] = {
    **{a: a for a in CANONICAL_ACTIONS},
    "arm": "arms",
    "fast_arms": "arms_fast",
    "fast_arm": "arms_fast",
    "arm_fast": "arms_fast",
    "fast_arm_motions": "arms_fast",
    "arms_fast_motions": "arms_fast",
    "lunges_flooring": "lunges",
    "lunge": "lunges",
    "head_shoulders": "head_and_shoulders",
    "jumping_jack": "jumping_jacks",
    "walk": "walking",
    "sit": "sitting",
}

_SEQ_KEYS = ("sensor_pos", "sensor_oris", "sensor_masks", "smpl_poses", "smpl_shape",
             "smpl_trans", "offset_means", "offset_covs", "offset_r")


def canonical_action(action: str) -> str | None:
    """Canonical action name for an action as written in a file name, or None if unknown.

    Case-insensitive; '-' and ' ' count as '_'. See :data:`ACTION_ALIASES`.
    """
    key = re.sub(r"[\s\-]+", "_", action.strip().lower())
    return ACTION_ALIASES.get(key)


@dataclass(frozen=True)
class SequenceName:
    """The parts of a sequence name ``<subject>_<action>_M`` (file: ``<id>_clean.npz``)."""

    id: str
    subject: str
    action: str
    canonical_action: str | None


def parse_sequence_name(name: str | os.PathLike) -> SequenceName:
    """Parse ``0402_arms_M``, ``0402_arms_M_clean.npz`` or a path to such a file.

    The id is the base name without ``.npz`` and ``_clean``; the subject is the part before the
    first '_', the action the rest without a trailing ``_M`` (what ``_M`` means is unknown; it is
    on every released file). Never fails: a name without '_' is all subject, with action ''.
    """
    base = os.path.basename(os.fspath(name))
    if base.lower().endswith(".npz"):
        base = base[:-4]
    if base.endswith("_clean"):
        base = base[: -len("_clean")]
    ident = base
    if base.endswith("_M"):
        base = base[:-2]
    subject, _, action = base.partition("_")
    return SequenceName(ident, subject, action, canonical_action(action) if action else None)


# --------------------------------------------------------------------------------------- npz access


class _PickledArray(Exception):
    """An npz member that is an object array (would need pickle, which we never load)."""


def open_npz(path: str | os.PathLike, what: str = "npz file") -> tuple[Path, np.lib.npyio.NpzFile]:
    """Open an ``.npz`` archive without pickle support; user-facing errors as DataFileError.

    Returns the path and the open archive (a context manager; close it).
    """
    p = Path(path)
    if not p.exists():
        raise DataFileError(f"{p}: no such {what}")
    if not p.is_file():
        raise DataFileError(f"{p}: is not a file (expected an {what})")
    if not zipfile.is_zipfile(p):
        raise DataFileError(f"{p}: not an .npz archive (not a zip file, or truncated)")
    try:
        npz = np.load(p, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DataFileError(f"{p}: cannot read the .npz archive ({e})") from None
    if not isinstance(npz, np.lib.npyio.NpzFile):
        raise DataFileError(f"{p}: is a single .npy array, expected an .npz archive")
    return p, npz


def npz_member(npz: np.lib.npyio.NpzFile, key: str, path: Path) -> np.ndarray:
    """One array of an open archive; a corrupt member raises DataFileError naming file and key.

    Raises ``_PickledArray`` for object arrays (the caller decides whether that is fatal).
    """
    try:
        return npz[key]
    except ValueError as e:
        if "pickle" in str(e).lower():
            raise _PickledArray(key) from None
        raise DataFileError(f"{path}: key '{key}' cannot be read ({e}); the file is corrupt") from None
    except (OSError, EOFError, zipfile.BadZipFile, zlib.error, KeyError) as e:
        raise DataFileError(f"{path}: key '{key}' cannot be read ({type(e).__name__}: {e}); "
                            f"the file is truncated or corrupt") from None


def _scalar_string(a: np.ndarray) -> str | None:
    """The string in a 0-d (or single-element) unicode/bytes array, else None."""
    if a.size != 1 or a.dtype.kind not in "US":
        return None
    v = a.reshape(-1)[0]
    return v.decode("utf-8", errors="replace") if isinstance(v, bytes) else str(v)


def _nonfinite_report(a: np.ndarray) -> str:
    bad = ~np.isfinite(a)
    n = int(bad.sum())
    where = np.argwhere(bad)[0]
    return f"{n} NaN/inf values (first at index {tuple(int(i) for i in where)})"


# ----------------------------------------------------------------------------------- the sequence


@dataclass(eq=False)
class EmposeSequence:
    """One EM-POSE sequence (real or written by us in the real format).

    Attributes:
        id: sequence id, e.g. ``'0402_arms_M'``.
        subject: e.g. ``'0402'``.
        action: the action as written in the file name, e.g. ``'fast_arm_motions'``.
        sensor_pos: ``(F, 12, 3)`` float32 sensor positions, metres, world frame.
        sensor_oris: ``(F, 12, 3, 3)`` float32 sensor rotations (columns = sensor axes in world).
        sensor_masks: ``(F, 12)`` bool, True = valid reading.
        smpl_poses: ``(F, 66)`` float32 ground-truth SMPL(-H) axis-angle, radians:
            root (3) + 21 body joints (63).
        smpl_shape: ``(10,)`` float32 ground-truth betas.
        smpl_trans: ``(F, 3)`` float32 ground-truth SMPL translation, metres.
        offset_means: ``(12, 3)`` float32 mean translational sensor offsets (vertex-local frame, m).
        offset_covs: ``(12, 3, 3)`` float32 covariances of the translational offsets (m^2).
        offset_r: ``(12, 3, 3)`` float32 rotational offsets (R = R_vertex @ r).
        fps: frame rate in Hz if the file stores one (only files written by us do), else None;
            the released files are at about :data:`REAL_DATA_FPS_ESTIMATE` Hz.
        path: the file it was read from (None if built in memory).
        num_nan_readings: how many (frame, sensor) readings were NaN/inf under a True mask in the
            file and were therefore marked invalid on reading.
    Sensors are in the order ``SENSOR_SET_12.names``.
    """

    id: str
    subject: str
    action: str
    sensor_pos: torch.Tensor
    sensor_oris: torch.Tensor
    sensor_masks: torch.Tensor
    smpl_poses: torch.Tensor
    smpl_shape: torch.Tensor
    smpl_trans: torch.Tensor
    offset_means: torch.Tensor
    offset_covs: torch.Tensor
    offset_r: torch.Tensor
    fps: float | None = None
    path: Path | None = None
    num_nan_readings: int = field(default=0)

    def __post_init__(self) -> None:
        f = self.smpl_poses.shape[0] if self.smpl_poses.dim() >= 1 else -1
        want = {
            "sensor_pos": (f, NUM_SENSORS, 3), "sensor_oris": (f, NUM_SENSORS, 3, 3),
            "sensor_masks": (f, NUM_SENSORS), "smpl_poses": (f, 66), "smpl_shape": (10,),
            "smpl_trans": (f, 3), "offset_means": (NUM_SENSORS, 3),
            "offset_covs": (NUM_SENSORS, 3, 3), "offset_r": (NUM_SENSORS, 3, 3),
        }
        for key, shape in want.items():
            t = getattr(self, key)
            if not isinstance(t, torch.Tensor):
                raise InputError(f"EmposeSequence {self.id!r}: {key} must be a torch.Tensor, "
                                 f"got {type(t).__name__}")
            if tuple(t.shape) != shape:
                raise InputError(f"EmposeSequence {self.id!r}: {key} has shape {tuple(t.shape)}, "
                                 f"expected {shape}")
        if self.sensor_masks.dtype != torch.bool:
            raise InputError(f"EmposeSequence {self.id!r}: sensor_masks must be bool, "
                             f"got {self.sensor_masks.dtype}")
        if self.fps is not None and not (np.isfinite(self.fps) and self.fps > 0):
            raise InputError(f"EmposeSequence {self.id!r}: fps must be positive, got {self.fps!r}")

    @property
    def num_frames(self) -> int:
        return int(self.smpl_poses.shape[0])

    @property
    def canonical_action(self) -> str | None:
        """The canonical action (one of :data:`CANONICAL_ACTIONS`) or None if unknown."""
        return canonical_action(self.action)

    @property
    def all_valid(self) -> torch.Tensor:
        """``(F,)`` bool: frames in which all 12 sensors are valid (the reference metric filter)."""
        return self.sensor_masks.all(-1)

    def offsets(self) -> SubjectOffsets:
        """The subject offsets stored in the sequence file as :class:`SubjectOffsets` (float64),
        with the reference SMPL-H site vertex ids (the sequence files do not store ids)."""
        ids = torch.tensor([SMPLH_SITE_VERTEX_IDS[n] for n in SENSOR_SET_12.names], dtype=torch.long)
        return SubjectOffsets(self.offset_means.double(), self.offset_covs.double(),
                              self.offset_r.double(), ids, self.subject)

    def measurements(self) -> SensorMeasurements:
        """The sensor stream as :class:`SensorMeasurements` ``(F, 12, ...)``, zero-filled under
        False masks, names ``SENSOR_SET_12.names``."""
        return SensorMeasurements(self.sensor_pos, self.sensor_oris, self.sensor_masks,
                                  tuple(SENSOR_SET_12.names)).zero_filled()


def _sensor_array(a: np.ndarray, key: str, path: Path, per_frame: tuple[int, ...]) -> np.ndarray:
    size = int(np.prod(per_frame))
    if a.ndim < 2 or int(np.prod(a.shape[1:])) != size:
        raise DataFileError(f"{path}: key '{key}' has shape {a.shape}, expected (F, {size}) or "
                            f"anything reshapeable to (F, {', '.join(map(str, per_frame))})")
    return a.reshape((a.shape[0],) + per_frame)


def _float_array(a: np.ndarray, key: str, path: Path) -> np.ndarray:
    if a.dtype.kind not in "fiu":
        raise DataFileError(f"{path}: key '{key}' has dtype {a.dtype}, expected a float array")
    return a


def read_sequence(path: str | os.PathLike, nan_readings: str = "mask") -> EmposeSequence:
    """Read an EM-POSE ``*_clean.npz`` file (the released files unchanged, or ours).

    Args:
        path: the ``.npz`` file.
        nan_readings: what to do with NaN/inf sensor readings under a True mask: ``"mask"``
            (default: mark them invalid, zero them, count them in ``num_nan_readings``, warn) or
            ``"error"`` (raise DataFileError).

    Returns:
        :class:`EmposeSequence` with float32 tensors (see its attributes for shapes and units).

    Raises:
        DataFileError: missing file, not a zip / truncated, missing key, wrong shape (e.g.
            ``smpl_poses`` (F, 72)), inconsistent frame counts, NaN/inf in the ground truth,
            non-boolean masks; the message names the file and the problem.
    """
    if nan_readings not in ("mask", "error"):
        raise InputError(f"nan_readings must be 'mask' or 'error', got {nan_readings!r}")
    p, npz = open_npz(path, "EM-POSE sequence file (*_clean.npz)")
    with npz:
        files = set(npz.files)
        missing = [k for k in _SEQ_KEYS if k not in files]
        if missing:
            raise DataFileError(f"{p}: missing key(s) {missing} (an EM-POSE *_clean.npz has "
                                f"{['id', *_SEQ_KEYS]})")
        raw: dict[str, np.ndarray] = {}
        for k in _SEQ_KEYS:
            try:
                raw[k] = npz_member(npz, k, p)
            except _PickledArray:
                raise DataFileError(f"{p}: key '{k}' is a pickled object array; expected numbers") \
                    from None
        ident = None
        if "id" in files:
            try:
                ident = _scalar_string(npz_member(npz, "id", p))
            except _PickledArray:
                ident = None  # needs pickle: fall back to the file name
        fps = None
        if "fps" in files:
            try:
                fa = npz_member(npz, "fps", p)
            except _PickledArray:
                raise DataFileError(f"{p}: key 'fps' is a pickled object array") from None
            if fa.size != 1 or fa.dtype.kind not in "fiu" or not np.isfinite(fa).all() \
                    or float(fa.reshape(-1)[0]) <= 0:
                raise DataFileError(f"{p}: key 'fps' must be one positive number, got {fa!r}")
            fps = float(fa.reshape(-1)[0])

    for k in _SEQ_KEYS:
        if k != "sensor_masks":
            _float_array(raw[k], k, p)
    pos = _sensor_array(raw["sensor_pos"], "sensor_pos", p, (NUM_SENSORS, 3))
    oris = _sensor_array(raw["sensor_oris"], "sensor_oris", p, (NUM_SENSORS, 3, 3))
    masks = raw["sensor_masks"]
    if masks.ndim != 2 or masks.shape[1] != NUM_SENSORS:
        raise DataFileError(f"{p}: key 'sensor_masks' has shape {masks.shape}, expected (F, 12)")
    if masks.dtype != np.bool_:
        if masks.dtype.kind not in "iuf" or not np.isin(masks, (0, 1)).all():
            raise DataFileError(f"{p}: key 'sensor_masks' must be boolean (or 0/1), "
                                f"got dtype {masks.dtype}")
        masks = masks.astype(bool)
    poses = raw["smpl_poses"]
    if poses.ndim != 2 or poses.shape[1] != 66:
        raise DataFileError(f"{p}: key 'smpl_poses' has shape {poses.shape}, expected (F, 66) "
                            f"(root 3 + 21 body joints 63, axis-angle; hands are not stored)")
    trans = raw["smpl_trans"]
    if trans.ndim != 2 or trans.shape[1] != 3:
        raise DataFileError(f"{p}: key 'smpl_trans' has shape {trans.shape}, expected (F, 3)")
    shape = raw["smpl_shape"]
    if shape.size != 10:
        raise DataFileError(f"{p}: key 'smpl_shape' has shape {shape.shape}, expected (10,)")
    shape = shape.reshape(10)
    for k, want in (("offset_means", (NUM_SENSORS, 3)), ("offset_covs", (NUM_SENSORS, 3, 3)),
                    ("offset_r", (NUM_SENSORS, 3, 3))):
        if raw[k].shape != want:
            raise DataFileError(f"{p}: key '{k}' has shape {raw[k].shape}, expected {want}")
    counts = {"sensor_pos": pos.shape[0], "sensor_oris": oris.shape[0],
              "sensor_masks": masks.shape[0], "smpl_poses": poses.shape[0],
              "smpl_trans": trans.shape[0]}
    if len(set(counts.values())) != 1:
        raise DataFileError(f"{p}: inconsistent frame counts: "
                            + ", ".join(f"{k} {v}" for k, v in counts.items()))
    if poses.shape[0] == 0:
        raise DataFileError(f"{p}: the sequence has no frames")
    for k, a in (("smpl_poses", poses), ("smpl_shape", shape), ("smpl_trans", trans),
                 ("offset_means", raw["offset_means"]), ("offset_covs", raw["offset_covs"]),
                 ("offset_r", raw["offset_r"])):
        if not np.isfinite(a).all():
            raise DataFileError(f"{p}: ground truth '{k}' contains {_nonfinite_report(a)}")

    pos = pos.astype(np.float32)  # astype copies: the arrays below are ours to modify
    oris = oris.astype(np.float32)
    masks = masks.copy()
    bad = ~(np.isfinite(pos).all(-1) & np.isfinite(oris).reshape(oris.shape[:2] + (9,)).all(-1))
    n_bad = int((bad & masks).sum())
    if n_bad:
        if nan_readings == "error":
            f0, s0 = np.argwhere(bad & masks)[0]
            raise DataFileError(f"{p}: {n_bad} sensor readings marked valid in 'sensor_masks' "
                                f"contain NaN/inf (first: frame {f0}, sensor {s0} "
                                f"'{SENSOR_SET_12.names[s0]}')")
        warnings.warn(f"{p}: {n_bad} sensor readings marked valid contain NaN/inf; "
                      f"they are treated as missing", stacklevel=2)
    masks &= ~bad
    pos[bad] = 0.0
    oris[bad] = 0.0

    name = parse_sequence_name(ident if ident else p.name)
    return EmposeSequence(
        id=name.id, subject=name.subject, action=name.action,
        sensor_pos=torch.from_numpy(pos), sensor_oris=torch.from_numpy(oris),
        sensor_masks=torch.from_numpy(masks),
        smpl_poses=torch.from_numpy(poses.astype(np.float32)),
        smpl_shape=torch.from_numpy(shape.astype(np.float32)),
        smpl_trans=torch.from_numpy(trans.astype(np.float32)),
        offset_means=torch.from_numpy(raw["offset_means"].astype(np.float32)),
        offset_covs=torch.from_numpy(raw["offset_covs"].astype(np.float32)),
        offset_r=torch.from_numpy(raw["offset_r"].astype(np.float32)),
        fps=fps, path=p, num_nan_readings=n_bad)


def _np32(t: torch.Tensor) -> np.ndarray:
    return t.detach().cpu().to(torch.float32).numpy()


def _atomic_savez(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """``np.savez_compressed`` to exactly ``path`` (no '.npz' appended), via a temp file + rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix="." + path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            np.savez_compressed(f, **arrays)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_sequence(path: str | os.PathLike, seq: EmposeSequence) -> Path:
    """Write ``seq`` in the layout of the released ``*_clean.npz`` files (compressed).

    Keys: ``id`` (0-d unicode), ``sensor_pos`` (F, 36), ``sensor_oris`` (F, 108; each sensor's
    3x3 matrix row-major), ``sensor_masks`` (F, 12) bool, ``smpl_poses`` (F, 66), ``smpl_shape``
    (10,), ``smpl_trans`` (F, 3), ``offset_means`` (12, 3), ``offset_covs`` (12, 3, 3),
    ``offset_r`` (12, 3, 3), all floats as float32; plus ``fps`` (0-d float64) if ``seq.fps`` is
    set. The file is written to exactly ``path`` (name it ``<id>_clean.npz`` for the dataset
    listing to find it). ``read_sequence(write_sequence(p, seq))`` reproduces every field exactly.

    Returns the path written.
    """
    if not isinstance(seq, EmposeSequence):
        raise InputError(f"write_sequence needs an EmposeSequence, got {type(seq).__name__}")
    p = Path(path)
    f = seq.num_frames
    arrays = {
        "id": np.array(seq.id, dtype=np.str_),
        "sensor_pos": _np32(seq.sensor_pos).reshape(f, NUM_SENSORS * 3),
        "sensor_oris": _np32(seq.sensor_oris).reshape(f, NUM_SENSORS * 9),
        "sensor_masks": seq.sensor_masks.detach().cpu().numpy().astype(bool),
        "smpl_poses": _np32(seq.smpl_poses),
        "smpl_shape": _np32(seq.smpl_shape),
        "smpl_trans": _np32(seq.smpl_trans),
        "offset_means": _np32(seq.offset_means),
        "offset_covs": _np32(seq.offset_covs),
        "offset_r": _np32(seq.offset_r),
    }
    if seq.fps is not None:
        arrays["fps"] = np.array(float(seq.fps), dtype=np.float64)
    _atomic_savez(p, arrays)
    return p


# -------------------------------------------------------------------------------------- offsets


def read_offsets(path: str | os.PathLike) -> SubjectOffsets:
    """Read a ``<subject>_offsets.npz`` file (``means`` (12, 3) m, ``covs`` (12, 3, 3) m^2, ``r``
    (12, 3, 3), ``vertex_ids`` (12,)) as :class:`SubjectOffsets` (float64); the subject is the
    file-name part before ``_offsets.npz``. Errors: DataFileError naming the file."""
    return SubjectOffsets.from_npz(path)


def write_offsets(path: str | os.PathLike, offsets: SubjectOffsets) -> Path:
    """Write :class:`SubjectOffsets` (all 12 sensors) as ``<subject>_offsets.npz`` (the reference
    keys, float64 / int64); returns the path."""
    if not isinstance(offsets, SubjectOffsets):
        raise InputError(f"write_offsets({path}) needs a SubjectOffsets, got {type(offsets).__name__}")
    p = Path(path)
    if p.suffix != ".npz":
        raise InputError(f"write_offsets: {p} must end in .npz (numpy would append it)")
    p.parent.mkdir(parents=True, exist_ok=True)
    offsets.to_npz(p)
    return p


# -------------------------------------------------------------------------------------- dataset


@dataclass(frozen=True)
class EmposeEntry:
    """One sequence file of a dataset listing (parsed from the file name, nothing read yet)."""

    path: Path
    id: str
    subject: str
    action: str
    canonical_action: str | None
    hold_out: bool


def _list_clean(folder: Path, hold_out: bool) -> list[EmposeEntry]:
    out = []
    for f in sorted(folder.glob("*" + CLEAN_SUFFIX), key=lambda q: q.name):
        if not f.is_file():
            continue
        n = parse_sequence_name(f.name)
        out.append(EmposeEntry(f, n.id, n.subject, n.action, n.canonical_action, hold_out))
    return out


def _list_offsets(folder: Path) -> dict[str, Path]:
    return {f.name[: -len(OFFSETS_SUFFIX)]: f
            for f in sorted(folder.glob("*" + OFFSETS_SUFFIX), key=lambda q: q.name) if f.is_file()}


class EmposeDataset:
    """The real EM-POSE data folder: a sorted listing of ``*_clean.npz`` files, read on access.

    Args:
        root: the dataset folder (``$EM_DATA_REAL``).
        hold_out: ``False`` (default): ``root/*_clean.npz`` only (subjects 1-4, like the reference
            test split); ``'only'``: ``root/hold_out/*_clean.npz`` only (subject 0715);
            ``'include'``: the root files, then the hold-out files. Each folder is listed
            non-recursively and sorted alphabetically by file name, as the reference does.
        nan_readings: passed to :func:`read_sequence`.

    Attributes:
        root: the folder.
        entries: the :class:`EmposeEntry` per file, in order.
        offsets_files: subject -> ``<subject>_offsets.npz`` path; the root folder's files, and the
            hold-out folder's (taking precedence) unless ``hold_out`` is False.

    Indexing reads one sequence: ``dataset[i] -> EmposeSequence``.

    Raises:
        DataFileError: ``root`` (or ``root/hold_out`` for ``'only'``) is not a folder, or no
            ``*_clean.npz`` is found there.
    """

    def __init__(self, root: str | os.PathLike, hold_out: bool | str = False,
                 nan_readings: str = "mask") -> None:
        if hold_out is None:
            hold_out = False
        if not (hold_out is False or (isinstance(hold_out, str) and hold_out in ("only", "include"))):
            raise InputError(f"hold_out must be False, 'only' or 'include', got {hold_out!r}")
        if nan_readings not in ("mask", "error"):
            raise InputError(f"nan_readings must be 'mask' or 'error', got {nan_readings!r}")
        self.root = Path(root)
        self.hold_out = hold_out
        self.nan_readings = nan_readings
        if not self.root.is_dir():
            raise DataFileError(f"{self.root}: EM-POSE data folder does not exist or is not a folder")
        ho = self.root / HOLD_OUT_DIR
        entries: list[EmposeEntry] = []
        if hold_out in (False, "include"):
            entries += _list_clean(self.root, False)
        if hold_out in ("only", "include") and ho.is_dir():
            entries += _list_clean(ho, True)
        if not entries:
            where = ho if hold_out == "only" else self.root
            raise DataFileError(f"no *{CLEAN_SUFFIX} found in {where}")
        self.entries: tuple[EmposeEntry, ...] = tuple(entries)
        self.offsets_files: dict[str, Path] = _list_offsets(self.root)
        if hold_out and ho.is_dir():
            self.offsets_files.update(_list_offsets(ho))

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> EmposeSequence:
        return read_sequence(self.entries[i].path, nan_readings=self.nan_readings)

    def __iter__(self) -> Iterator[EmposeSequence]:
        for i in range(len(self)):
            yield self[i]

    def __repr__(self) -> str:
        return (f"EmposeDataset({str(self.root)!r}, hold_out={self.hold_out!r}: "
                f"{len(self)} sequences, subjects {list(self.subjects)})")

    @property
    def paths(self) -> list[Path]:
        return [e.path for e in self.entries]

    @property
    def ids(self) -> list[str]:
        return [e.id for e in self.entries]

    @property
    def subjects(self) -> tuple[str, ...]:
        """Sorted unique subjects of the listed sequences."""
        return tuple(sorted({e.subject for e in self.entries}))

    def index(self, ident: str) -> int:
        """Position of the sequence with id ``ident`` (e.g. ``'0402_arms_M'``); InputError if absent."""
        for i, e in enumerate(self.entries):
            if e.id == ident:
                return i
        raise InputError(f"no sequence {ident!r} in {self.root} (have {self.ids})")

    def offsets(self, subject: str):
        """``SubjectOffsets`` of ``subject`` read from its ``<subject>_offsets.npz``."""
        if subject not in self.offsets_files:
            raise DataFileError(f"no {subject}{OFFSETS_SUFFIX} in {self.root}"
                                + (f" or {self.root / HOLD_OUT_DIR}" if self.hold_out else ""))
        return read_offsets(self.offsets_files[subject])
