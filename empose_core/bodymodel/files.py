"""Body-model files: loading, validation, model-type detection and checksums.

Accepted files:

* ``.npz`` (read with ``allow_pickle=False``): the AMASS SMPL-H ``model.npz`` layout (``v_template``
  (V, 3), ``f`` (F, 3), ``J_regressor`` (J, V) dense, ``weights`` (V, J), ``posedirs`` (V, 3, P),
  ``shapedirs`` (V, 3, K), ``kintree_table`` (2, J)), the same keys for SMPL (24 joints) and
  SMPL-X-style files (55 joints), plus the optional keys ``model_name`` (0-d str) and
  ``joint_names`` (J,) str of the embedded default;
* ``.pkl``: SMPL / SMPL-H pickles (chumpy arrays, scipy.sparse ``J_regressor``) read through the
  restricted unpickler of :mod:`empose_core.bodymodel.unpickle`.

Everything is cast to float64 (faces and parents to int64) whatever the file's dtype. Ignored keys:
``J`` (redundant with ``J_regressor @ v_template``), ``*_prior``, ``bs_*``, ``dmpls``, hand-PCA keys
and any other key. The model type comes from the posedirs width P (207 -> 'smpl', 459 -> 'smplh',
486 -> 'smplx', i.e. 9 (J - 1)) or, for zero-sized posedirs, from the joint count (24/52/55).

Decisions (not fixed by the file formats):

* all shape components are kept (16 for AMASS SMPL-H, 10 or 300 for SMPL); :class:`BodyModel`
  chooses how many to use;
* SMPL-X ``shapedirs`` hold shape and expression directions together: with more than 300 columns
  the first 300 are shape and the rest expression; with exactly 20 columns (the first SMPL-X
  release) 10 + 10; otherwise all are shape. Expression directions are kept apart in
  ``BodyModelData.expression_dirs`` and not used by the skinning;
* all-zero posedirs are stored as a read-only broadcast zero array (no memory) of the same shape;
* without ``kintree_table`` the standard tree of the detected type is used; without
  ``joint_names`` the standard names;
* ``name`` is the file's ``model_name`` key if present, else the file name.
"""
from __future__ import annotations

import hashlib
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from empose_core.bodymodel.skeleton import NUM_JOINTS, joint_names_for, parents_for
from empose_core.bodymodel.unpickle import restricted_load, to_plain
from empose_core.errors import ModelFileError

REQUIRED_KEYS: tuple[str, ...] = ("v_template", "f", "J_regressor", "weights", "posedirs", "shapedirs")
_POSEDIRS_TO_TYPE: dict[int, str] = {207: "smpl", 459: "smplh", 486: "smplx"}
_JOINTS_TO_TYPE: dict[int, str] = {j: t for t, j in NUM_JOINTS.items()}
_WANTED_KEYS: tuple[str, ...] = REQUIRED_KEYS + ("kintree_table", "model_name", "joint_names")
_SMPLX_SHAPE_SPACE = 300


@dataclass(frozen=True, eq=False)
class BodyModelData:
    """The arrays of one body model (numpy, float64, read-only), in the SMPL frame (metres, y up).

    Attributes:
        v_template: ``(V, 3)`` mean-shape rest vertices, metres.
        faces: ``(F, 3)`` int64 triangle vertex indices.
        J_regressor: ``(J, V)`` dense joint regressor (rest joints = ``J_regressor @ vertices``).
        weights: ``(V, J)`` skinning weights, rows sum to 1.
        posedirs: ``(V, 3, P)`` pose correctives, P = 9 (J - 1) or 0; the pose feature is
            ``(R_j - I)`` of joints 1..J-1 flattened row-major.
        shapedirs: ``(V, 3, K)`` shape directions, metres per unit beta (all K of the file).
        parents: ``(J,)`` int64, root parent -1, ``parents[j] < j``.
        joint_names: the J joint names.
        model_type: 'smpl', 'smplh' or 'smplx'.
        name: a display name (``model_name`` key or the file name).
        source: the resolved file path, or None for arrays not read from a file.
        sha256: hex sha256 of the file's bytes, or None.
        expression_dirs: SMPL-X ``(V, 3, E)`` expression directions, or None (never used by LBS).
    """

    v_template: np.ndarray
    faces: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    posedirs: np.ndarray
    shapedirs: np.ndarray
    parents: np.ndarray
    joint_names: tuple[str, ...]
    model_type: str
    name: str
    source: str | None = None
    sha256: str | None = None
    expression_dirs: np.ndarray | None = None

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_joints(self) -> int:
        return int(self.J_regressor.shape[0])

    @property
    def num_betas(self) -> int:
        """Number of shape components in the file (all of them are kept)."""
        return int(self.shapedirs.shape[2])

    @property
    def has_posedirs(self) -> bool:
        """False when the pose correctives are zero-sized or all zero (skinning skips them)."""
        p = self.posedirs
        return p.shape[2] > 0 and p.strides != (0, 0, 0) and bool(np.any(p))


def file_sha256(path: str | os.PathLike) -> str:
    """Hex sha256 of the bytes of ``path``."""
    with open(path, "rb") as fh:
        return hashlib.file_digest(fh, "sha256").hexdigest()


def detect_model_type(posedirs_width: int, num_joints: int, label: str = "model") -> str:
    """Model type from the posedirs width P (207/459/486) or, for P = 0, the joint count (24/52/55).

    Raises ModelFileError (prefixed with ``label``) when neither identifies an SMPL-family model
    or they contradict each other.
    """
    if posedirs_width:
        mtype = _POSEDIRS_TO_TYPE.get(posedirs_width)
        if mtype is None:
            raise ModelFileError(
                f"{label}: key 'posedirs' has {posedirs_width} pose components; expected 207 (SMPL), "
                "459 (SMPL-H), 486 (SMPL-X) or 0")
        if NUM_JOINTS[mtype] != num_joints:
            raise ModelFileError(
                f"{label}: key 'posedirs' has {posedirs_width} pose components ({mtype}, "
                f"{NUM_JOINTS[mtype]} joints) but 'J_regressor' has {num_joints} joints")
        return mtype
    mtype = _JOINTS_TO_TYPE.get(num_joints)
    if mtype is None:
        raise ModelFileError(
            f"{label}: key 'J_regressor' has {num_joints} joints; expected 24 (SMPL), 52 (SMPL-H) "
            "or 55 (SMPL-X)")
    return mtype


def load_body_model_file(path: str | os.PathLike) -> BodyModelData:
    """Load and validate a body-model file (``.npz`` or ``.pkl``, see the module docstring).

    Args:
        path: the model file.

    Returns:
        BodyModelData with ``source`` = the resolved path and ``sha256`` of the file.

    Raises:
        ModelFileError: missing/unreadable file, unknown extension, missing keys, wrong or
            inconsistent shapes, non-finite values, faces out of range, bad kinematic tree.
        UnsafePickleError: a ``.pkl`` that asks for a global outside the allowed set.
    """
    p = Path(os.path.expanduser(os.fspath(path)))
    label = str(p)
    if not p.is_file():
        raise ModelFileError(f"{label}: body-model file not found")
    suffix = p.suffix.lower()
    if suffix == ".npz":
        arrays = _read_npz(p, label)
    elif suffix == ".pkl":
        obj = restricted_load(p, label, resolve=False)
        if not isinstance(obj, dict):
            raise ModelFileError(f"{label}: the pickle holds a {type(obj).__name__}, expected a dict of arrays")
        arrays = {k: to_plain(obj[k], f"{label}: key {k!r}") for k in _WANTED_KEYS if k in obj}
    else:
        raise ModelFileError(f"{label}: unknown body-model file type {p.suffix!r} (expected .npz or .pkl)")
    return body_model_data_from_arrays(arrays, label=label, name=None, source=str(p.resolve()),
                                       sha256=file_sha256(p))


def _read_npz(p: Path, label: str) -> dict[str, Any]:
    try:
        with np.load(p, allow_pickle=False) as npz:
            out: dict[str, Any] = {}
            for key in _WANTED_KEYS:
                if key in npz.files:
                    try:
                        out[key] = npz[key]
                    except ValueError as exc:  # object arrays need pickle, which stays off
                        raise ModelFileError(f"{label}: key {key!r} cannot be read without pickle ({exc})") from None
            return out
    except ModelFileError:
        raise
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as exc:
        raise ModelFileError(f"{label}: not a readable .npz file ({exc})") from None


def body_model_data_from_arrays(arrays: Mapping[str, Any], *, label: str = "model", name: str | None = None,
                                source: str | None = None, sha256: str | None = None) -> BodyModelData:
    """Validate a mapping of model arrays (file keys: ``v_template``, ``f``, ...) into BodyModelData.

    ``label`` prefixes every error message (normally the file path). ``name`` overrides the
    display name (default: the ``model_name`` key, else the file name of ``label``).
    Raises ModelFileError as :func:`load_body_model_file`.
    """
    missing = [k for k in REQUIRED_KEYS if k not in arrays]
    if missing:
        raise ModelFileError(f"{label}: missing key(s) {', '.join(repr(k) for k in missing)} "
                             f"(a body-model file needs {', '.join(REQUIRED_KEYS)})")
    v_template = _float(arrays, "v_template", label)
    if v_template.ndim != 2 or v_template.shape[1] != 3 or v_template.shape[0] == 0:
        raise ModelFileError(f"{label}: key 'v_template' has shape {v_template.shape}, expected (V, 3)")
    nv = v_template.shape[0]
    jreg = _float(arrays, "J_regressor", label)
    if jreg.ndim != 2 or jreg.shape[1] != nv or jreg.shape[0] == 0:
        raise ModelFileError(f"{label}: key 'J_regressor' has shape {jreg.shape}, expected (J, {nv})")
    nj = jreg.shape[0]
    weights = _float(arrays, "weights", label)
    _expect_shape(weights, (nv, nj), "weights", label)
    row_err = float(np.abs(weights.sum(axis=1) - 1.0).max())
    if row_err > 1e-3:
        raise ModelFileError(f"{label}: key 'weights' rows must sum to 1 (largest deviation {row_err:.3g})")
    shapedirs = _float(arrays, "shapedirs", label)
    if shapedirs.ndim != 3 or shapedirs.shape[:2] != (nv, 3):
        raise ModelFileError(f"{label}: key 'shapedirs' has shape {shapedirs.shape}, expected ({nv}, 3, K)")
    raw = arrays["posedirs"]
    if isinstance(raw, np.ndarray) and raw.ndim == 3 and raw.dtype.kind == "f" and raw.size and not np.any(raw):
        # all-zero pose correctives (the embedded default): skip the float64 copy (~150 MB, 0.3 s)
        posedirs = np.broadcast_to(np.float64(0.0), raw.shape)
    else:
        posedirs = _float(arrays, "posedirs", label)
    if posedirs.ndim != 3 or posedirs.shape[:2] != (nv, 3):
        raise ModelFileError(f"{label}: key 'posedirs' has shape {posedirs.shape}, expected ({nv}, 3, P)")
    model_type = detect_model_type(posedirs.shape[2], nj, label)
    faces = _faces(arrays["f"], nv, label)
    parents = _parents(arrays.get("kintree_table"), model_type, nj, label)

    joint_names = joint_names_for(model_type)
    if "joint_names" in arrays:
        names = np.asarray(arrays["joint_names"])
        if names.shape != (nj,) or names.dtype.kind not in "US":
            raise ModelFileError(f"{label}: key 'joint_names' has shape {names.shape} and dtype {names.dtype}, "
                                 f"expected ({nj},) strings")
        joint_names = tuple(_to_str(n) for n in names.tolist())

    expression_dirs = None
    if model_type == "smplx":
        k = shapedirs.shape[2]
        split = _SMPLX_SHAPE_SPACE if k > _SMPLX_SHAPE_SPACE else (10 if k == 20 else k)
        if split < k:
            expression_dirs = _readonly(shapedirs[:, :, split:].copy())
            shapedirs = shapedirs[:, :, :split].copy()

    if posedirs.shape[2] and not np.any(posedirs):
        posedirs = np.broadcast_to(np.float64(0.0), posedirs.shape)  # no memory for all-zero correctives
    if name is None:
        name = _to_str(np.asarray(arrays["model_name"]).tolist()) if "model_name" in arrays else Path(label).name
    return BodyModelData(
        v_template=_readonly(v_template), faces=_readonly(faces), J_regressor=_readonly(jreg),
        weights=_readonly(weights), posedirs=_readonly(posedirs), shapedirs=_readonly(shapedirs),
        parents=_readonly(parents), joint_names=joint_names, model_type=model_type, name=name,
        source=source, sha256=sha256, expression_dirs=expression_dirs)


def _float(arrays: Mapping[str, Any], key: str, label: str) -> np.ndarray:
    value = arrays[key]
    if hasattr(value, "toarray"):  # a scipy.sparse matrix handed in directly
        value = value.toarray()
    try:
        a = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ModelFileError(f"{label}: key {key!r} is not a numeric array ({exc})") from None
    if not np.all(np.isfinite(a)):
        raise ModelFileError(f"{label}: key {key!r} contains {int(np.size(a) - np.isfinite(a).sum())} "
                             "non-finite values (NaN or inf)")
    return a


def _expect_shape(a: np.ndarray, shape: tuple[int, ...], key: str, label: str) -> None:
    if a.shape != shape:
        raise ModelFileError(f"{label}: key {key!r} has shape {a.shape}, expected {shape}")


def _faces(value: Any, nv: int, label: str) -> np.ndarray:
    f = np.asarray(value)
    if f.ndim != 2 or f.shape[1] != 3:
        raise ModelFileError(f"{label}: key 'f' has shape {f.shape}, expected (F, 3)")
    if f.dtype.kind == "f":
        if not np.all(np.isfinite(f)) or np.any(f != np.round(f)):
            raise ModelFileError(f"{label}: key 'f' must hold integer vertex indices")
    elif f.dtype.kind not in "iu":
        raise ModelFileError(f"{label}: key 'f' has dtype {f.dtype}, expected integers")
    f = f.astype(np.int64)
    if f.size and (f.min() < 0 or f.max() >= nv):
        raise ModelFileError(f"{label}: key 'f' has vertex indices in [{f.min()}, {f.max()}], "
                             f"outside [0, {nv - 1}]")
    return f


def _parents(kintree: Any, model_type: str, nj: int, label: str) -> np.ndarray:
    if kintree is None:
        return np.asarray(parents_for(model_type), dtype=np.int64)
    k = np.asarray(kintree)
    if k.shape != (2, nj) or k.dtype.kind not in "iuf":
        raise ModelFileError(f"{label}: key 'kintree_table' has shape {k.shape}, expected (2, {nj})")
    if not np.array_equal(k[1].astype(np.int64), np.arange(nj)):
        raise ModelFileError(f"{label}: key 'kintree_table' row 1 must be the joint ids 0..{nj - 1}")
    raw = k[0].astype(np.float64)
    # The root's parent is stored as 4294967295 (uint32 -1) in MPI files, or -1.
    if not (raw[0] == -1 or raw[0] >= nj):
        raise ModelFileError(f"{label}: key 'kintree_table': joint 0 must be the root (parent -1 or "
                             f"4294967295), got parent {raw[0]:.0f}")
    parents = np.empty(nj, dtype=np.int64)
    parents[0] = -1
    parents[1:] = raw[1:].astype(np.int64)
    bad = [j for j in range(1, nj) if not 0 <= parents[j] < j]
    if bad:
        j = bad[0]
        raise ModelFileError(f"{label}: key 'kintree_table': joint {j} has parent {raw[j]:.0f}; every "
                             "parent must be a joint with a smaller index (one root, topological order)")
    return parents


def _to_str(v: Any) -> str:
    return v.decode("utf-8", "replace") if isinstance(v, bytes) else str(v)


def _readonly(a: np.ndarray) -> np.ndarray:
    if a.flags.writeable:
        a.setflags(write=False)
    return a
