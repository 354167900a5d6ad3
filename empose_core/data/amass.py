"""AMASS motion sequences: read one ``*_poses.npz``, resample it to 60 fps, walk a directory tree.

File layout (body-models 1.4): ``poses`` (T, 156) SMPL-H axis-angle = root 3 + 21 body joints 63
+ left hand 45 + right hand 45 (SMPL-X releases: (T, 165) = root 3 + body 63 + jaw 3 + eyes 6 +
hands 90; the first 66 are root + body in both), ``trans`` (T, 3) metres (the model origin, not the
pelvis), ``betas`` (16,) of the gendered model, ``gender`` (str, or bytes such as ``b'female'``),
``mocap_framerate`` (SMPL-X releases: ``mocap_frame_rate``), ``dmpls`` (T, 8, ignored).
Frames: AMASS is y-up like SMPL (our core frame); nothing is rotated here.

As the reference preprocessing (reference-spec 1.3) we keep ``poses[:, :66]``, ``betas[:10]``,
``trans``, the frame rate and ``gender``, and resample to 60 fps (:mod:`empose_core.data.resample`:
SQUAD on quaternions for every joint, not-a-knot cubic spline for the translation; output samples
after the last input frame hold the last frame, where the reference extrapolates). We also keep
all pose columns (``full_poses``, resampled alike) and all betas (``betas_full``).

Walking a tree (:func:`find_amass_files`): every ``*.npz`` below the root, recursively, sorted by
relative path, except per-subject ``*shape.npz`` files and the reference denylist
:data:`DEFAULT_DENYLIST` (matched on the file name).
"""
from __future__ import annotations

import math
import numbers
import os
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np
import torch

from empose_core.data.empose_format import _PickledArray, _scalar_string, npz_member, open_npz
from empose_core.data.resample import resample_axis_angle, resample_translation
from empose_core.errors import DataFileError, InputError

__all__ = ["AmassSequence", "read_amass_sequence", "find_amass_files", "iter_amass",
           "DEFAULT_DENYLIST", "AMASS_FPS", "BODY_POSE_DIM", "POSE_DIMS"]

#: Files the reference preprocessing skips (file names, anywhere in the tree).
DEFAULT_DENYLIST: tuple[str, ...] = ("MTR03_poses.npz", "WalkingStraightBackwards08_poses.npz")
#: The training frame rate (Hz) the reference resamples AMASS to.
AMASS_FPS = 60.0
#: Root (3) + 21 body joints (63), axis-angle.
BODY_POSE_DIM = 66
#: Accepted widths of ``poses``: SMPL-H and SMPL-X releases.
POSE_DIMS: dict[int, str] = {156: "smplh", 165: "smplx"}
_RATE_KEYS = ("mocap_framerate", "mocap_frame_rate")


@dataclass(eq=False)
class AmassSequence:
    """One AMASS sequence, resampled to ``fps``.

    Attributes:
        poses: ``(T, 66)`` float32 axis-angle (radians): root orientation (3) + 21 body joints (63).
        full_poses: ``(T, 156)`` (SMPL-H) or ``(T, 165)`` (SMPL-X) float32, all pose columns of the
            file, resampled like ``poses`` (``full_poses[:, :66] == poses``).
        betas: ``(10,)`` float32, the first 10 betas (what the reference keeps).
        betas_full: ``(N,)`` float32, all betas of the file (16 for SMPL-H AMASS).
        trans: ``(T, 3)`` float32 translation of the model origin, metres, y-up world.
        gender: 'male', 'female', 'neutral' as in the file (bytes decoded), 'unknown' if absent.
        source_fps: frame rate of the file (Hz).
        fps: frame rate after resampling (Hz).
        model_type: 'smplh' (156 pose columns) or 'smplx' (165).
        path: the file.
        id: the path relative to the walked root (posix), or the file name when read directly.
    Resampled rotations: angles in [0, pi] except on samples that coincide with an input frame,
    which are copied unchanged from the file.
    """

    poses: torch.Tensor
    full_poses: torch.Tensor
    betas: torch.Tensor
    betas_full: torch.Tensor
    trans: torch.Tensor
    gender: str
    source_fps: float
    fps: float
    model_type: str
    path: Path
    id: str

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def duration(self) -> float:
        """Seconds covered by the frames, ``T / fps``."""
        return self.num_frames / self.fps

    @property
    def root_orient(self) -> torch.Tensor:
        """``(T, 3)`` root orientation, axis-angle."""
        return self.poses[:, :3]

    @property
    def body_pose(self) -> torch.Tensor:
        """``(T, 63)`` the 21 body joints, axis-angle."""
        return self.poses[:, 3:BODY_POSE_DIM]


def _get(npz, key: str, p: Path) -> np.ndarray:
    try:
        return npz_member(npz, key, p)
    except _PickledArray:
        raise DataFileError(f"{p}: key '{key}' is a pickled object array; expected numbers") from None


def _finite(a: np.ndarray, key: str, p: Path) -> None:
    if a.dtype.kind not in "fiu":
        raise DataFileError(f"{p}: key '{key}' has dtype {a.dtype}, expected numbers")
    bad = ~np.isfinite(a)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise DataFileError(f"{p}: key '{key}' contains {int(bad.sum())} NaN/inf values "
                            f"(first at index {first})")


def read_amass_sequence(path: str | os.PathLike, target_fps: float | None = AMASS_FPS,
                        method: str = "squad", ident: str | None = None) -> AmassSequence:
    """Read one AMASS sequence file and resample it.

    Args:
        path: an AMASS ``*_poses.npz`` (SMPL-H; SMPL-X ``*_stageii.npz`` files also work: their
            first 66 pose columns are root + body).
        target_fps: output frame rate in Hz (default 60, as the reference); None keeps the file's.
        method: rotation interpolation, ``"squad"`` (default, as the reference) or ``"slerp"``.
        ident: the ``id`` to give the sequence (default: the file name).

    Returns:
        :class:`AmassSequence` with ``T = ceil(F * target_fps / source_fps)`` frames.

    Raises:
        DataFileError: missing/unreadable file, missing keys (``poses``, ``trans``, ``betas``, a
            frame rate), wrong widths, inconsistent frame counts, zero frames, NaN/inf, a
            non-positive frame rate; the message names the file and the problem.
    """
    if target_fps is not None and (isinstance(target_fps, bool)
                                   or not isinstance(target_fps, numbers.Real)
                                   or not math.isfinite(target_fps) or target_fps <= 0):
        raise InputError(f"target_fps must be a positive number or None, got {target_fps!r}")
    p, npz = open_npz(path, "AMASS sequence file (.npz)")
    with npz:
        files = set(npz.files)
        if "poses" not in files and p.name.endswith("shape.npz"):
            raise DataFileError(f"{p}: is a per-subject shape file (betas, gender), not a motion "
                                f"sequence")
        rate_key = next((k for k in _RATE_KEYS if k in files), None)
        missing = [k for k in ("poses", "trans", "betas") if k not in files]
        if rate_key is None:
            missing.append("mocap_framerate (or mocap_frame_rate)")
        if missing:
            raise DataFileError(f"{p}: missing key(s) {missing} for an AMASS sequence "
                                f"(found {sorted(files)})")
        poses = _get(npz, "poses", p)
        trans = _get(npz, "trans", p)
        betas = _get(npz, "betas", p)
        rate = _get(npz, rate_key, p)
        gender = "unknown"
        if "gender" in files:
            try:
                g = _scalar_string(npz_member(npz, "gender", p))
            except _PickledArray:
                g = None  # would need pickle; the gender is never used by the models
            gender = g.strip() if g else "unknown"

    if poses.ndim != 2 or poses.shape[1] not in POSE_DIMS:
        raise DataFileError(f"{p}: key 'poses' has shape {poses.shape}, expected (T, 156) (SMPL-H) "
                            f"or (T, 165) (SMPL-X)")
    model_type = POSE_DIMS[poses.shape[1]]
    if poses.shape[0] == 0:
        raise DataFileError(f"{p}: the sequence has zero frames")
    if trans.ndim != 2 or trans.shape[1] != 3:
        raise DataFileError(f"{p}: key 'trans' has shape {trans.shape}, expected (T, 3)")
    if trans.shape[0] != poses.shape[0]:
        raise DataFileError(f"{p}: inconsistent frame counts: poses {poses.shape[0]}, "
                            f"trans {trans.shape[0]}")
    if betas.ndim == 2 and betas.shape[0] == 1:
        betas = betas[0]
    if betas.ndim != 1 or betas.shape[0] < 10:
        raise DataFileError(f"{p}: key 'betas' has shape {betas.shape}, expected (N,) with N >= 10 "
                            f"(16 for SMPL-H)")
    for k, a in (("poses", poses), ("trans", trans), ("betas", betas), (rate_key, rate)):
        _finite(a, k, p)
    if rate.size != 1 or float(rate.reshape(-1)[0]) <= 0:
        raise DataFileError(f"{p}: key '{rate_key}' must be one positive frame rate, got "
                            f"{rate.reshape(-1)[:3].tolist()}")
    source_fps = float(rate.reshape(-1)[0])
    fps = source_fps if target_fps is None else float(target_fps)

    full = torch.from_numpy(poses.astype(np.float64))
    tr = torch.from_numpy(trans.astype(np.float64))
    if fps != source_fps:
        f = full.shape[0]
        full = resample_axis_angle(full.reshape(f, -1, 3), source_fps, fps, method=method)
        full = full.reshape(full.shape[0], -1)
        tr = resample_translation(tr, source_fps, fps)
    full32 = full.to(torch.float32)
    b = torch.from_numpy(betas.astype(np.float32))
    return AmassSequence(poses=full32[:, :BODY_POSE_DIM].clone(), full_poses=full32,
                         betas=b[:10].clone(), betas_full=b, trans=tr.to(torch.float32),
                         gender=gender, source_fps=source_fps, fps=fps, model_type=model_type,
                         path=p, id=ident if ident is not None else p.name)


def find_amass_files(root: str | os.PathLike, denylist: Iterable[str] = DEFAULT_DENYLIST,
                     datasets: Iterable[str] | None = None) -> list[Path]:
    """All AMASS sequence files below ``root``, sorted by path relative to ``root``.

    Args:
        root: the AMASS folder holding the sub-datasets (``root/CMU/01/01_01_poses.npz``, ...).
        denylist: file names to skip anywhere in the tree (default: the reference's two).
        datasets: restrict to these sub-dataset folders of ``root`` (e.g. ``['CMU', 'BMLmovi']``).

    Skips ``*shape.npz`` and hidden files; does not follow symlinked folders. Deterministic.

    Raises:
        DataFileError: ``root`` (or a named dataset) is not a folder, or no sequence file is found.
    """
    r = Path(root)
    if not r.is_dir():
        raise DataFileError(f"{r}: AMASS folder does not exist or is not a folder")
    deny = set(denylist)
    tops = [r]
    if datasets is not None:
        tops = []
        for d in datasets:
            t = r / d
            if not t.is_dir():
                have = sorted(c.name for c in r.iterdir() if c.is_dir())
                raise DataFileError(f"{t}: no such AMASS sub-dataset folder (have {have})")
            tops.append(t)
    found: set[Path] = set()
    for top in tops:
        for dirpath, dirnames, filenames in os.walk(top):
            dirnames[:] = [d for d in dirnames if not d.startswith(".")]
            for fn in filenames:
                if (fn.endswith(".npz") and not fn.endswith("shape.npz") and fn not in deny
                        and not fn.startswith(".")):
                    found.add(Path(dirpath) / fn)
    files = sorted(found, key=lambda q: q.relative_to(r).as_posix())
    if not files:
        raise DataFileError(f"no AMASS sequence files (*.npz, excluding *shape.npz) found under "
                            f"{', '.join(str(t) for t in tops)}")
    return files


def iter_amass(root: str | os.PathLike, target_fps: float | None = AMASS_FPS,
               method: str = "squad", denylist: Iterable[str] = DEFAULT_DENYLIST,
               datasets: Iterable[str] | None = None,
               skip_errors: bool = False) -> Iterator[AmassSequence]:
    """Read every sequence of :func:`find_amass_files` in order, resampled to ``target_fps``.

    Each sequence's ``id`` is its path relative to ``root`` (as the reference's LMDB ``id``).
    With ``skip_errors`` a file that raises DataFileError is skipped with a warning instead of
    stopping the walk.
    """
    r = Path(root)
    for f in find_amass_files(r, denylist=denylist, datasets=datasets):
        try:
            yield read_amass_sequence(f, target_fps=target_fps, method=method,
                                      ident=f.relative_to(r).as_posix())
        except DataFileError as e:
            if not skip_errors:
                raise
            warnings.warn(f"skipping AMASS file: {e}", stacklevel=2)
