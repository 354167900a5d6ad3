"""EM tracking accuracy: how much EM sensors and an optical reference disagree (supplement Sec. 5).

Two time-aligned streams of 6-DoF poses of the same S sensors, both calibrated to one world frame:
EM ``(p^M(t), R^M(t))`` and optical ``(p^O(t), R^O(t))``. Under perfect agreement a constant rigid
transform relates them; what changes over time is the disagreement:

* position: ``t = mean_t (p^M(t) - p^O(t))`` and ``e_pos(t) = ||p^M(t) - p^O(t) - t||``;
* angle: ``U S V^T = SVD(sum_t R^M(t)^T R^O(t))``, ``R = U diag(1, 1, sign det(U V^T)) V^T`` (the
  Procrustes-optimal constant rotation, i.e. the chordal average of ``R^M(t)^T R^O(t)``), and
  ``e_ang(t) = dist(q(R^M(t) R), q(R^O(t)))`` with the quaternion distance
  ``dist(q1, q2) = acos(2 <q1, q2>^2 - 1)``.

Only frames valid in both streams are used (per sensor). Statistics per sensor (and pooled over all
sensors): mean, standard deviation (ddof 0), median and 95th percentile (linear interpolation), in
millimetres and degrees.

Decision: ``position_frame='world'`` (default) is the supplement's constant world-frame offset.
``'sensor'`` instead takes the offset in the optical body's frame, ``R^O(t)^T (p^M(t) - p^O(t))``,
which is the right model when the optical rigid body's origin is not at the EM sensor (a lever arm
that turns with the sensor); ``e_pos`` is then ``||R^O(t) (d(t) - t)||``, the same length in world.

File formats (``docs/em-accuracy.md``): npz with ``positions`` (T, S, 3) metres, ``quaternions``
(T, S, 4) (x, y, z, w) or ``rotations`` (T, S, 3, 3), optional ``names`` (S,) and ``valid`` (T, S);
or CSV with the columns ``frame,sensor,x,y,z,qx,qy,qz,qw`` (and an optional ``valid``).
Quaternions are (x, y, z, w) everywhere.
"""
from __future__ import annotations

import csv
import math
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from empose_core.errors import DataFileError, InputError
from empose_core.geometry import nearest_rotation, rotation_average
from empose_core.rotations import matrix_to_quaternion, quaternion_to_matrix

__all__ = [
    "QUATERNION_NORM_TOL", "ROTATION_TOL", "CSV_COLUMNS", "PoseStream", "read_pose_stream", "write_pose_stream",
    "quaternion_distance", "positional_disagreement", "angular_disagreement", "ErrorSummary", "SensorAccuracy",
    "EmAccuracyResult", "em_accuracy", "plot_em_accuracy",
]

#: Largest accepted | ||q|| - 1 | of a stored quaternion (they are normalised after the check).
QUATERNION_NORM_TOL = 1e-2
#: Largest accepted ``max |R^T R - I|`` of a stored rotation matrix (projected onto SO(3) after the check).
ROTATION_TOL = 1e-3
CSV_COLUMNS = ("frame", "sensor", "x", "y", "z", "qx", "qy", "qz", "qw")


@dataclass(frozen=True, eq=False)
class PoseStream:
    """6-DoF poses of S sensors over T frames.

    Attributes:
        positions: ``(T, S, 3)`` float64, metres (zeros where not valid).
        rotations: ``(T, S, 3, 3)`` float64 rotation matrices (identity where not valid).
        valid: ``(T, S)`` bool.
        names: the S sensor names (``'0'``, ``'1'``, ... if the file has none).
        frames: ``(T,)`` int64 frame numbers (CSV), or None (npz: 0..T-1).
        path: the file read, if any.
    """

    positions: torch.Tensor
    rotations: torch.Tensor
    valid: torch.Tensor
    names: tuple[str, ...]
    frames: torch.Tensor | None = None
    path: Path | None = None

    @property
    def num_frames(self) -> int:
        return int(self.positions.shape[0])

    @property
    def num_sensors(self) -> int:
        return int(self.positions.shape[1])

    @property
    def label(self) -> str:
        return str(self.path) if self.path is not None else "stream"

    def select(self, names: Sequence[str]) -> "PoseStream":
        """The stream with its sensors reordered to ``names`` (all must be present)."""
        idx = torch.tensor([self.names.index(n) for n in names], dtype=torch.long)
        return PoseStream(self.positions[:, idx], self.rotations[:, idx], self.valid[:, idx], tuple(names),
                          self.frames, self.path)


# ------------------------------------------------------------------------------------------- reading


def _check_rotations(r: np.ndarray, valid: np.ndarray, label: str) -> np.ndarray:
    err = np.abs(np.swapaxes(r, -1, -2) @ r - np.eye(3)).max(axis=(-1, -2))
    det = np.linalg.det(r)
    bad = valid & ((err > ROTATION_TOL) | (det <= 0))
    if bad.any():
        f0, s0 = np.argwhere(bad)[0]
        raise DataFileError(f"{label}: {int(bad.sum())} entries of 'rotations' are not rotation matrices "
                            f"(first: frame {f0}, sensor {s0}; max |R^T R - I| = {err[f0, s0]:.3g}, "
                            f"det = {det[f0, s0]:.3g})")
    return r


def _check_quaternions(q: np.ndarray, valid: np.ndarray, label: str, what: str) -> np.ndarray:
    n = np.linalg.norm(q, axis=-1)
    bad = valid & (np.abs(n - 1.0) > QUATERNION_NORM_TOL)
    if bad.any():
        f0, s0 = np.argwhere(bad)[0]
        raise DataFileError(f"{label}: {int(bad.sum())} {what} have a norm off 1 by more than "
                            f"{QUATERNION_NORM_TOL:g} (first: frame {f0}, sensor {s0}, norm {n[f0, s0]:.4g}); "
                            f"expected unit quaternions (x, y, z, w)")
    return q


def _finish(pos: np.ndarray, rot: np.ndarray | None, quat: np.ndarray | None, valid: np.ndarray,
            names: tuple[str, ...], frames: np.ndarray | None, p: Path, what_q: str) -> PoseStream:
    """Check NaN (under valid), norms; zero-fill invalid entries; build the stream."""
    t_len, s = pos.shape[:2]
    ori = quat if quat is not None else rot
    flat = ori.reshape(t_len, s, -1)
    for key, a in (("positions", pos.reshape(t_len, s, -1)), ("quaternions" if quat is not None else "rotations", flat)):
        bad = valid & ~np.isfinite(a).all(-1)
        if bad.any():
            f0, s0 = np.argwhere(bad)[0]
            raise DataFileError(f"{p}: {int(bad.sum())} valid samples of '{key}' contain NaN/inf "
                                f"(first: frame {f0}, sensor {s0} '{names[s0]}'); mark them invalid in 'valid' "
                                f"or remove them")
    pos = np.where(valid[..., None], pos, 0.0)
    if quat is not None:
        quat = np.where(valid[..., None], quat, np.array([0.0, 0.0, 0.0, 1.0]))
        _check_quaternions(quat, valid, str(p), what_q)
        r = quaternion_to_matrix(torch.as_tensor(quat / np.linalg.norm(quat, axis=-1, keepdims=True)))
    else:
        rot = np.where(valid[..., None, None], rot, np.eye(3))
        _check_rotations(rot, valid, str(p))
        r = nearest_rotation(torch.as_tensor(rot))
    return PoseStream(torch.as_tensor(pos, dtype=torch.float64), r.to(torch.float64), torch.as_tensor(valid),
                      names, None if frames is None else torch.as_tensor(frames, dtype=torch.int64), p)


def _read_npz(p: Path) -> PoseStream:
    if not zipfile.is_zipfile(p):
        raise DataFileError(f"{p}: not an .npz archive (not a zip file, or truncated)")
    try:
        with np.load(p, allow_pickle=False) as z:
            keys = set(z.files)
            arrs = {k: np.asarray(z[k]) for k in ("positions", "quaternions", "rotations", "names", "valid")
                    if k in keys}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as e:
        raise DataFileError(f"{p}: cannot read the .npz archive ({type(e).__name__}: {e})") from None
    if "positions" not in arrs:
        raise DataFileError(f"{p}: missing key 'positions' (T, S, 3); found {sorted(keys)}")
    has_q, has_r = "quaternions" in arrs, "rotations" in arrs
    if has_q == has_r:
        raise DataFileError(f"{p}: needs exactly one of 'quaternions' (T, S, 4) (x, y, z, w) or "
                            f"'rotations' (T, S, 3, 3); found {sorted(keys)}")
    pos = arrs["positions"]
    if pos.ndim != 3 or pos.shape[2] != 3 or pos.shape[0] == 0 or pos.shape[1] == 0:
        raise DataFileError(f"{p}: key 'positions' has shape {pos.shape}, expected (T, S, 3) with T, S >= 1")
    t_len, s = pos.shape[:2]
    key = "quaternions" if has_q else "rotations"
    want = (t_len, s, 4) if has_q else (t_len, s, 3, 3)
    ori = arrs[key]
    if ori.shape != want:
        raise DataFileError(f"{p}: key '{key}' has shape {ori.shape}, expected {want} (as 'positions' {pos.shape})")
    for k, a in (("positions", pos), (key, ori)):
        if a.dtype.kind not in "fiu":
            raise DataFileError(f"{p}: key '{k}' has dtype {a.dtype}, expected numbers")
    if "valid" in arrs:
        valid = arrs["valid"]
        if valid.shape != (t_len, s):
            raise DataFileError(f"{p}: key 'valid' has shape {valid.shape}, expected {(t_len, s)}")
        if valid.dtype != np.bool_:
            if valid.dtype.kind not in "iuf" or not np.isin(valid, (0, 1)).all():
                raise DataFileError(f"{p}: key 'valid' must be boolean (or 0/1), got dtype {valid.dtype}")
            valid = valid.astype(bool)
    else:
        valid = np.ones((t_len, s), dtype=bool)
    if "names" in arrs:
        nm = arrs["names"]
        if nm.shape != (s,) or nm.dtype.kind not in "US":
            raise DataFileError(f"{p}: key 'names' must be {s} strings (S,), got shape {nm.shape} dtype {nm.dtype}")
        names = tuple(v.decode() if isinstance(v, bytes) else str(v) for v in nm.tolist())
        if len(set(names)) != s:
            raise DataFileError(f"{p}: key 'names' has duplicates: {list(names)}")
    else:
        names = tuple(str(i) for i in range(s))
    return _finish(pos.astype(np.float64), None if has_q else ori.astype(np.float64),
                   ori.astype(np.float64) if has_q else None, valid, names, None, p, "quaternions")


def _read_csv(p: Path) -> PoseStream:
    try:
        with open(p, newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except (OSError, UnicodeDecodeError) as e:
        raise DataFileError(f"{p}: cannot read the CSV file ({type(e).__name__}: {e})") from None
    rows = [r for r in rows if r and any(c.strip() for c in r)]
    if not rows:
        raise DataFileError(f"{p}: empty CSV file (expected the header {','.join(CSV_COLUMNS)})")
    header = [c.strip().lower() for c in rows[0]]
    missing = [c for c in CSV_COLUMNS if c not in header]
    if missing:
        raise DataFileError(f"{p}: the header lacks column(s) {missing}; expected {','.join(CSV_COLUMNS)} "
                            f"(optional: valid), got {','.join(header)}")
    col = {c: header.index(c) for c in CSV_COLUMNS}
    vcol = header.index("valid") if "valid" in header else None
    if len(rows) < 2:
        raise DataFileError(f"{p}: no data rows after the header")
    frames: list[int] = []
    sensors: list[str] = []
    vals = np.empty((len(rows) - 1, 7))
    valid_rows = np.ones(len(rows) - 1, dtype=bool)
    for i, r in enumerate(rows[1:]):
        line = i + 2
        if len(r) < len(header):
            raise DataFileError(f"{p}: line {line} has {len(r)} fields, the header has {len(header)}")
        try:
            frames.append(int(r[col["frame"]]))
        except ValueError:
            raise DataFileError(f"{p}: line {line}: frame {r[col['frame']]!r} is not an integer") from None
        sensors.append(r[col["sensor"]].strip())
        if not sensors[-1]:
            raise DataFileError(f"{p}: line {line}: empty sensor name")
        try:
            vals[i] = [float(r[col[c]]) for c in CSV_COLUMNS[2:]]
        except ValueError:
            raise DataFileError(f"{p}: line {line}: x..qw must be numbers, got "
                                f"{[r[col[c]] for c in CSV_COLUMNS[2:]]}") from None
        if vcol is not None:
            v = r[vcol].strip().lower()
            if v not in ("0", "1", "true", "false"):
                raise DataFileError(f"{p}: line {line}: valid must be 0/1/true/false, got {r[vcol]!r}")
            valid_rows[i] = v in ("1", "true")
    names = tuple(dict.fromkeys(sensors))  # order of first appearance
    uframes = np.unique(np.asarray(frames, dtype=np.int64))
    t_len, s = len(uframes), len(names)
    fi = np.searchsorted(uframes, np.asarray(frames, dtype=np.int64))
    index = {n: k for k, n in enumerate(names)}
    si = np.asarray([index[n] for n in sensors])
    seen = np.zeros((t_len, s), dtype=bool)
    pos = np.zeros((t_len, s, 3))
    quat = np.tile(np.array([0.0, 0.0, 0.0, 1.0]), (t_len, s, 1))
    valid = np.zeros((t_len, s), dtype=bool)
    for i in range(len(fi)):
        if seen[fi[i], si[i]]:
            raise DataFileError(f"{p}: line {i + 2}: frame {frames[i]}, sensor {sensors[i]!r} appears twice")
        seen[fi[i], si[i]] = True
        pos[fi[i], si[i]] = vals[i, :3]
        quat[fi[i], si[i]] = vals[i, 3:]
        valid[fi[i], si[i]] = valid_rows[i]
    return _finish(pos, None, quat, valid, names, uframes, p, "quaternions (qx, qy, qz, qw)")


def read_pose_stream(path: str | os.PathLike) -> PoseStream:
    """Read a pose stream from ``.npz`` or ``.csv`` (format in the module docstring).

    Missing CSV rows (a frame without a sensor) and ``valid == False`` samples are not valid.
    Quaternions are (x, y, z, w); they must have unit norm within :data:`QUATERNION_NORM_TOL`
    and are then normalised; rotation matrices must be orthonormal within :data:`ROTATION_TOL`
    with det > 0 and are then projected onto SO(3).

    Raises:
        DataFileError: missing/unreadable file, missing keys or columns, wrong shapes, NaN/inf in a
            valid sample, bad quaternion norms, non-rotation matrices, duplicate rows or names.
    """
    p = Path(path)
    if not p.is_file():
        raise DataFileError(f"{p}: no such pose-stream file")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        return _read_npz(p)
    if suffix == ".csv":
        return _read_csv(p)
    raise DataFileError(f"{p}: unknown pose-stream format '{p.suffix}' (expected .npz or .csv)")


def write_pose_stream(path: str | os.PathLike, positions: torch.Tensor, rotations: torch.Tensor,
                      names: Sequence[str] | None = None, valid: torch.Tensor | None = None) -> Path:
    """Write a pose stream (``positions`` (T, S, 3) m, ``rotations`` (T, S, 3, 3)) as ``.npz`` (keys
    ``positions``, ``quaternions`` (x, y, z, w), ``names``, ``valid``) or ``.csv`` (one row per valid
    sample, ``frame`` = 0..T-1). Returns the path."""
    p = Path(path)
    pos = positions.detach().double().cpu().numpy()
    q = matrix_to_quaternion(rotations.detach().double().cpu()).numpy()
    t_len, s = pos.shape[:2]
    nm = [str(i) for i in range(s)] if names is None else [str(n) for n in names]
    v = np.ones((t_len, s), dtype=bool) if valid is None else valid.detach().cpu().numpy().astype(bool)
    p.parent.mkdir(parents=True, exist_ok=True)
    if p.suffix.lower() == ".npz":
        np.savez(p, positions=pos, quaternions=q, names=np.array(nm), valid=v)
    elif p.suffix.lower() == ".csv":
        with open(p, "w", newline="", encoding="utf-8") as fh:
            w = csv.writer(fh)
            w.writerow(CSV_COLUMNS)
            for t in range(t_len):
                for k in range(s):
                    if v[t, k]:
                        w.writerow([t, nm[k], *(f"{x:.9g}" for x in pos[t, k]), *(f"{x:.9g}" for x in q[t, k])])
    else:
        raise InputError(f"write_pose_stream: {p} must end in .npz or .csv")
    return p


# ------------------------------------------------------------------------------------------- maths


def quaternion_distance(q1: torch.Tensor, q2: torch.Tensor) -> torch.Tensor:
    """Supplement Sec. 5: ``acos(2 <q1, q2>^2 - 1)`` (radians, in [0, pi]) for unit quaternions
    (x, y, z, w) ``(..., 4)``; sign-invariant. Evaluated in float64 (acos near 1 loses precision in
    float32); equals :func:`empose_core.rotations.quaternion_angle`. Returns ``(...)`` in the input dtype."""
    dot = (q1.double() * q2.double()).sum(-1)
    return torch.acos((2.0 * dot * dot - 1.0).clamp(-1.0, 1.0)).to(q1.dtype)


def _weights(valid: torch.Tensor | None, shape: tuple[int, int], device) -> torch.Tensor:
    if valid is None:
        return torch.ones(shape, dtype=torch.bool, device=device)
    if tuple(valid.shape) != shape:
        raise InputError(f"valid: has shape {tuple(valid.shape)}, expected {shape}")
    return valid.to(torch.bool)


def positional_disagreement(p_em: torch.Tensor, p_opt: torch.Tensor, valid: torch.Tensor | None = None,
                            r_opt: torch.Tensor | None = None, position_frame: str = "world"
                            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame positional disagreement after removing the mean offset (supplement Sec. 5).

    Args:
        p_em, p_opt: ``(T, S, 3)`` positions (metres, one world frame).
        valid: ``(T, S)`` bool, samples to use (default all).
        r_opt: ``(T, S, 3, 3)`` optical rotations, needed for ``position_frame='sensor'``.
        position_frame: ``'world'`` (supplement: constant offset in world) or ``'sensor'`` (constant
            offset in the optical body's frame).
    Returns:
        ``e`` ``(T, S)`` metres (0 where not valid) and the mean offset ``t`` ``(S, 3)`` (world or
        sensor frame).
    """
    if p_em.shape != p_opt.shape or p_em.dim() != 3 or p_em.shape[-1] != 3:
        raise InputError(f"p_em {tuple(p_em.shape)} and p_opt {tuple(p_opt.shape)} must both be (T, S, 3)")
    w = _weights(valid, tuple(p_em.shape[:2]), p_em.device)
    d = p_em - p_opt
    if position_frame == "sensor":
        if r_opt is None or tuple(r_opt.shape) != tuple(p_em.shape) + (3,):
            raise InputError("position_frame='sensor' needs r_opt of shape (T, S, 3, 3)")
        d = (r_opt.transpose(-1, -2) @ d[..., None])[..., 0]
    elif position_frame != "world":
        raise InputError(f"position_frame: must be 'world' or 'sensor', got {position_frame!r}")
    wf = w.to(d.dtype)[..., None]
    d = torch.where(w[..., None], d, torch.zeros_like(d))
    n = wf.sum(0).clamp_min(1.0)
    t = (d * wf).sum(0) / n
    e = (d - t).norm(dim=-1)
    return torch.where(w, e, torch.zeros_like(e)), t


def angular_disagreement(r_em: torch.Tensor, r_opt: torch.Tensor, valid: torch.Tensor | None = None
                         ) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame angular disagreement after the Procrustes-optimal constant rotation (supplement Sec. 5).

    ``R = rotation_average(R^M(t)^T R^O(t))`` over the valid frames (SVD with the determinant fix),
    ``e(t) = quaternion_distance(q(R^M(t) R), q(R^O(t)))``.

    Args:
        r_em, r_opt: ``(T, S, 3, 3)`` rotations (one world frame).
        valid: ``(T, S)`` bool (default all).
    Returns:
        ``e`` ``(T, S)`` radians in [0, pi] (0 where not valid) and ``R`` ``(S, 3, 3)``.
    """
    if r_em.shape != r_opt.shape or r_em.dim() != 4 or r_em.shape[-2:] != (3, 3):
        raise InputError(f"r_em {tuple(r_em.shape)} and r_opt {tuple(r_opt.shape)} must both be (T, S, 3, 3)")
    w = _weights(valid, tuple(r_em.shape[:2]), r_em.device)
    rel = r_em.transpose(-1, -2) @ r_opt
    rel = torch.where(w[..., None, None], rel, torch.zeros_like(rel))
    r = rotation_average(rel.transpose(0, 1), w.transpose(0, 1).to(rel.dtype))  # (S, 3, 3)
    e = quaternion_distance(matrix_to_quaternion(r_em @ r[None]), matrix_to_quaternion(r_opt))
    return torch.where(w, e, torch.zeros_like(e)), r


# ------------------------------------------------------------------------------------------- report


@dataclass(frozen=True)
class ErrorSummary:
    """Summary of one error sample (its unit is the caller's: mm or degrees)."""

    mean: float
    std: float
    median: float
    p95: float
    max: float
    n: int

    @classmethod
    def of(cls, x: np.ndarray) -> "ErrorSummary":
        x = np.asarray(x, dtype=np.float64)
        if x.size == 0:
            nan = float("nan")
            return cls(nan, nan, nan, nan, nan, 0)
        return cls(float(x.mean()), float(x.std()), float(np.median(x)), float(np.percentile(x, 95)),
                   float(x.max()), int(x.size))

    def to_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass(frozen=True)
class SensorAccuracy:
    """One sensor: ``position`` in mm, ``angle`` in degrees; the constant offset ``offset_m`` (3,)
    (world or sensor frame, metres) and the constant rotation's angle ``rotation_deg``."""

    name: str
    frames: int
    position: ErrorSummary
    angle: ErrorSummary
    offset_m: tuple[float, float, float]
    rotation_deg: float

    def to_dict(self) -> dict[str, Any]:
        return {"name": self.name, "frames": self.frames, "position_mm": self.position.to_dict(),
                "angle_deg": self.angle.to_dict(), "offset_m": list(self.offset_m),
                "rotation_deg": self.rotation_deg}


@dataclass(frozen=True, eq=False)
class EmAccuracyResult:
    """Per-sensor and pooled disagreement.

    Attributes:
        sensors: one :class:`SensorAccuracy` per sensor.
        overall: ``(position mm, angle deg)`` summaries pooled over all sensors' valid frames.
        pos_mm: ``(T, S)`` per-frame position disagreement (mm, 0 where not valid).
        ang_deg: ``(T, S)`` per-frame angular disagreement (deg, 0 where not valid).
        valid: ``(T, S)`` bool, frames valid in both streams.
        rotations: ``(S, 3, 3)`` the constant rotations R; offsets: ``(S, 3)`` the mean offsets t.
        position_frame: 'world' or 'sensor'.
        em_path, optical_path: the files compared, if any.
    """

    sensors: tuple[SensorAccuracy, ...]
    overall: tuple[ErrorSummary, ErrorSummary]
    pos_mm: torch.Tensor
    ang_deg: torch.Tensor
    valid: torch.Tensor
    rotations: torch.Tensor
    offsets: torch.Tensor
    position_frame: str = "world"
    em_path: Path | None = None
    optical_path: Path | None = None

    def to_dict(self) -> dict[str, Any]:
        def clean(v: Any) -> Any:  # JSON has no NaN
            if isinstance(v, float) and not math.isfinite(v):
                return None
            if isinstance(v, dict):
                return {k: clean(x) for k, x in v.items()}
            if isinstance(v, list):
                return [clean(x) for x in v]
            return v
        return clean({
            "em": None if self.em_path is None else str(self.em_path),
            "optical": None if self.optical_path is None else str(self.optical_path),
            "position_frame": self.position_frame,
            "sensors": [s.to_dict() for s in self.sensors],
            "overall": {"position_mm": self.overall[0].to_dict(), "angle_deg": self.overall[1].to_dict()},
        })

    def format_table(self) -> str:
        head = (f"{'sensor':<18} {'frames':>6} | {'pos mm: mean':>12} {'std':>6} {'median':>6} {'p95':>6} | "
                f"{'ang deg: mean':>13} {'std':>6} {'median':>6} {'p95':>6}")
        lines = [head, "-" * len(head)]

        def row(name: str, n: int, p: ErrorSummary, a: ErrorSummary) -> str:
            return (f"{name:<18} {n:>6} | {p.mean:>12.2f} {p.std:>6.2f} {p.median:>6.2f} {p.p95:>6.2f} | "
                    f"{a.mean:>13.2f} {a.std:>6.2f} {a.median:>6.2f} {a.p95:>6.2f}")
        for s in self.sensors:
            lines.append(row(s.name, s.frames, s.position, s.angle))
        lines.append("-" * len(head))
        lines.append(row("all", self.overall[0].n, *self.overall))
        lines.append(f"position: after removing the mean offset ({self.position_frame} frame); angle: after "
                     f"the Procrustes-optimal constant rotation, quaternion distance")
        return "\n".join(lines)


def em_accuracy(em: PoseStream, optical: PoseStream, position_frame: str = "world",
                min_frames: int = 2) -> EmAccuracyResult:
    """Disagreement of an EM stream with an optical reference (supplement Sec. 5).

    The streams must have the same frames (same T; for CSV the same frame numbers) and the same
    sensor names (the optical stream is reordered to the EM order when both have names in a
    different order). Only frames valid in both are used.

    Raises:
        InputError: different lengths, frames or sensors; a sensor with fewer than ``min_frames``
            jointly valid frames.
    """
    if em.num_frames != optical.num_frames:
        raise InputError(f"length mismatch: {em.label} has {em.num_frames} frames, {optical.label} has "
                         f"{optical.num_frames}; the streams must be time-aligned frame by frame")
    if em.frames is not None and optical.frames is not None and not torch.equal(em.frames, optical.frames):
        k = int(torch.nonzero(em.frames != optical.frames)[0])
        raise InputError(f"frame mismatch: {em.label} and {optical.label} list different frame numbers "
                         f"(first difference at position {k}: {int(em.frames[k])} vs {int(optical.frames[k])})")
    if set(em.names) != set(optical.names) or em.num_sensors != optical.num_sensors:
        only_em = [n for n in em.names if n not in optical.names]
        only_opt = [n for n in optical.names if n not in em.names]
        raise InputError(f"different sensors: {em.label} has {list(em.names)}, {optical.label} has "
                         f"{list(optical.names)} (only in EM: {only_em}, only in optical: {only_opt})")
    if optical.names != em.names:
        optical = optical.select(em.names)
    valid = em.valid & optical.valid
    n = valid.sum(0)
    few = [f"'{em.names[i]}' ({int(n[i])})" for i in range(em.num_sensors) if int(n[i]) < min_frames]
    if few:
        raise InputError(f"too few frames valid in both {em.label} and {optical.label} for sensor(s) "
                         f"{', '.join(few)}: at least {min_frames} needed")
    e_p, t = positional_disagreement(em.positions, optical.positions, valid, optical.rotations, position_frame)
    e_a, r = angular_disagreement(em.rotations, optical.rotations, valid)
    pos_mm = e_p * 1000.0
    ang_deg = e_a * (180.0 / math.pi)
    ident = torch.eye(3, dtype=r.dtype).expand_as(r)
    r_ang = quaternion_distance(matrix_to_quaternion(r), matrix_to_quaternion(ident)) * (180.0 / math.pi)
    sensors = []
    for i, name in enumerate(em.names):
        v = valid[:, i]
        sensors.append(SensorAccuracy(name, int(n[i]), ErrorSummary.of(pos_mm[v, i].numpy()),
                                      ErrorSummary.of(ang_deg[v, i].numpy()),
                                      tuple(float(x) for x in t[i]),  # type: ignore[arg-type]
                                      float(r_ang[i])))
    overall = (ErrorSummary.of(pos_mm[valid].numpy()), ErrorSummary.of(ang_deg[valid].numpy()))
    return EmAccuracyResult(tuple(sensors), overall, pos_mm, ang_deg, valid, r, t, position_frame,
                            em.path, optical.path)


def plot_em_accuracy(result: EmAccuracyResult, path: str | os.PathLike) -> Path:
    """Per-sensor box plots of the position (mm) and angle (deg) disagreement, written as PNG
    (headless Agg canvas; no pyplot state). Returns the path."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    p = Path(path)
    names = [s.name for s in result.sensors]
    v = result.valid
    pos = [result.pos_mm[v[:, i], i].numpy() for i in range(len(names))]
    ang = [result.ang_deg[v[:, i], i].numpy() for i in range(len(names))]
    fig = Figure(figsize=(max(6.0, 0.7 * len(names) + 3), 6.5), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 1, sharex=True)
    for ax, data, label in ((axes[0], pos, "position disagreement [mm]"),
                            (axes[1], ang, "angular disagreement [deg]")):
        ax.boxplot(data, showfliers=True, flierprops=dict(markersize=2))
        ax.set_ylabel(label)
        ax.grid(True, axis="y", alpha=0.3)
    axes[1].set_xticks(range(1, len(names) + 1), names, rotation=40, ha="right")
    fig.suptitle("EM vs optical disagreement (after the constant offset / rotation)")
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=110)
    return p
