"""A restricted unpickler for SMPL / SMPL-H ``.pkl`` model files, without chumpy or scipy.

Pickles can run arbitrary code: every global a pickle names (a class or function it calls) goes
through :meth:`RestrictedUnpickler.find_class`, which allows only what a body-model file needs and
raises :class:`~empose_core.errors.UnsafePickleError` for everything else *before* anything is
called. Allowed:

* numpy's array reconstruction (``numpy[._]core.multiarray._reconstruct`` / ``scalar``,
  ``numpy[._]core.numeric._frombuffer``, ``numpy.ndarray``, ``numpy.dtype``) and ``_codecs.encode``
  (bytes in protocol-2 pickles written by Python 3);
* ``copy_reg._reconstructor`` (Python-2 protocol 0/1 objects), restricted to the classes below;
* any ``chumpy.*`` class: replaced by :class:`ChumpyStandIn`, which keeps the pickled state; the
  array is taken from the state's ``'x'`` key (a plain ``Ch``), or from ``'a'`` indexed by
  ``'idxs'`` (a reordering ``Select``). Any other chumpy expression cannot be evaluated without
  chumpy and gives a :class:`~empose_core.errors.ModelFileError`;
* ``scipy.sparse`` CSC/CSR matrices (``scipy.sparse.csc.csc_matrix``, ``scipy.sparse._csc.csc_matrix``,
  the ``csr`` equivalents and the ``scipy.sparse`` top-level names): replaced by
  :class:`SparseStandIn`, rebuilt as a dense float64 ndarray by numpy alone (scipy is not imported).

After unpickling, :func:`to_plain` replaces the stand-ins by ndarrays. Python-2 pickles are read
with ``encoding='latin1'``.
"""
from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from empose_core.errors import ModelFileError, UnsafePickleError

try:  # numpy >= 2
    from numpy._core import multiarray as _multiarray
    from numpy._core import numeric as _numeric
except ImportError:  # pragma: no cover - numpy 1.x
    from numpy.core import multiarray as _multiarray  # type: ignore[no-redef]
    from numpy.core import numeric as _numeric  # type: ignore[no-redef]


class _StateStandIn:
    """Base of the stand-ins: constructed with any arguments, keeps only the pickled state."""

    state: Any = None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.state = None

    def __setstate__(self, state: Any) -> None:
        self.state = state


class ChumpyStandIn(_StateStandIn):
    """Stands in for a pickled chumpy object; keeps its pickled state (a dict) and class name."""

    chumpy_class = "chumpy.ch.Ch"

    def to_array(self, where: str) -> np.ndarray:
        """The ndarray this chumpy object holds; ``where`` names it in error messages."""
        state = self.state
        if isinstance(state, dict):
            if "x" in state:
                return np.asarray(to_plain(state["x"], where))
            if "a" in state and "idxs" in state:
                a = np.asarray(to_plain(state["a"], where))
                idxs = np.asarray(to_plain(state["idxs"], where))
                out = a.ravel()[idxs.ravel()]
                shape = state.get("preferred_shape")
                return out.reshape(shape if shape is not None else idxs.shape)
        raise ModelFileError(
            f"{where}: holds a chumpy expression ({self.chumpy_class}) that cannot be evaluated "
            "without chumpy (no 'x' array in its state); convert the file to .npz with plain arrays")


class SparseStandIn(_StateStandIn):
    """Stands in for a pickled ``scipy.sparse`` CSC/CSR matrix; becomes a dense ndarray."""

    sparse_format = "csc"

    def to_array(self, where: str) -> np.ndarray:
        """The matrix as a dense float64 ndarray (duplicate entries are summed, like scipy)."""
        st = self.state
        try:
            shape = st.get("_shape", st.get("shape"))
            rows, cols = int(shape[0]), int(shape[1])
            data = np.asarray(st["data"], dtype=np.float64)
            indices = np.asarray(st["indices"], dtype=np.int64)
            indptr = np.asarray(st["indptr"], dtype=np.int64)
        except (AttributeError, KeyError, TypeError, IndexError, ValueError) as exc:
            raise ModelFileError(f"{where}: unreadable scipy.sparse matrix in the pickle ({exc})") from None
        major = cols if self.sparse_format == "csc" else rows
        minor = rows if self.sparse_format == "csc" else cols
        if (indptr.shape != (major + 1,) or indptr[0] != 0 or indptr[-1] != len(data)
                or np.any(np.diff(indptr) < 0) or len(indices) != len(data)
                or (len(indices) and (indices.min() < 0 or indices.max() >= minor))):
            raise ModelFileError(f"{where}: inconsistent {self.sparse_format} sparse matrix of shape "
                                 f"({rows}, {cols}) in the pickle")
        outer = np.repeat(np.arange(major), np.diff(indptr))
        dense = np.zeros((rows, cols), dtype=np.float64)
        if self.sparse_format == "csc":
            np.add.at(dense, (indices, outer), data)
        else:
            np.add.at(dense, (outer, indices), data)
        return dense


class _CscStandIn(SparseStandIn):
    sparse_format = "csc"


class _CsrStandIn(SparseStandIn):
    sparse_format = "csr"


def _safe_reconstructor(cls: Any, base: Any, state: Any) -> Any:
    # copy_reg._reconstructor(cls, base, state) would call base.__new__(cls, state): only allow our
    # own stand-ins (on object) so that it cannot become a way around find_class.
    if base is object and isinstance(cls, type) and issubclass(cls, (ChumpyStandIn, SparseStandIn)):
        return cls()
    raise UnsafePickleError(
        f"pickle calls copy_reg._reconstructor with {getattr(cls, '__name__', cls)!r}, which is not allowed")


_NUMPY_GLOBALS: dict[tuple[str, str], Any] = {}
for _mod in ("numpy.core.multiarray", "numpy._core.multiarray"):
    _NUMPY_GLOBALS[(_mod, "_reconstruct")] = _multiarray._reconstruct
    _NUMPY_GLOBALS[(_mod, "scalar")] = _multiarray.scalar
for _mod in ("numpy.core.numeric", "numpy._core.numeric"):  # protocol-5 array pickles
    _NUMPY_GLOBALS[(_mod, "_frombuffer")] = _numeric._frombuffer
for _mod in ("numpy", "numpy.core.multiarray", "numpy._core.multiarray"):
    _NUMPY_GLOBALS[(_mod, "ndarray")] = np.ndarray
    _NUMPY_GLOBALS[(_mod, "dtype")] = np.dtype

_SPARSE_MODULES = ("scipy.sparse", "scipy.sparse.csc", "scipy.sparse._csc", "scipy.sparse.csr",
                   "scipy.sparse._csr", "scipy.sparse.compressed", "scipy.sparse._compressed")


class RestrictedUnpickler(pickle.Unpickler):
    """``pickle.Unpickler`` that resolves only the globals a body-model pickle needs (module doc)."""

    def find_class(self, module: str, name: str) -> Any:
        key = (module, name)
        if key in _NUMPY_GLOBALS:
            return _NUMPY_GLOBALS[key]
        if key == ("_codecs", "encode"):
            import _codecs

            return _codecs.encode
        if key in (("copy_reg", "_reconstructor"), ("copyreg", "_reconstructor")):
            return _safe_reconstructor
        if key in (("__builtin__", "object"), ("builtins", "object")):
            return object
        if module == "chumpy" or module.startswith("chumpy."):
            # One subclass per chumpy class so that error messages can name it.
            return type(name, (ChumpyStandIn,), {"chumpy_class": f"{module}.{name}"})
        if module in _SPARSE_MODULES and name in ("csc_matrix", "csr_matrix"):
            return _CscStandIn if name == "csc_matrix" else _CsrStandIn
        raise UnsafePickleError(
            f"pickle refers to the global '{module}.{name}', which the restricted unpickler refuses "
            "(only numpy arrays, chumpy arrays and scipy.sparse CSC/CSR matrices are allowed)")

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"pickle uses a persistent id ({pid!r}), which is not allowed")


def to_plain(obj: Any, where: str = "pickle") -> Any:
    """Replace chumpy / sparse stand-ins in ``obj`` (dicts, lists, tuples) by numpy arrays."""
    if isinstance(obj, (ChumpyStandIn, SparseStandIn)):
        return obj.to_array(where)
    if isinstance(obj, dict):
        return {k: to_plain(v, where) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(to_plain(v, where) for v in obj)
    return obj


def restricted_load(source: str | Path | bytes | BinaryIO, name: str | None = None, resolve: bool = True) -> Any:
    """Unpickle ``source`` (a path, the pickle's bytes, or a binary file object) safely.

    Returns the unpickled object; with ``resolve`` the chumpy / sparse stand-ins are replaced by
    numpy arrays (otherwise call :func:`to_plain` on the parts you need, so that an unused chumpy
    expression does not fail the load). ``name`` (default: the path) prefixes error messages.
    Raises UnsafePickleError for a disallowed global, ModelFileError for a missing, truncated or
    corrupt file.
    """
    if isinstance(source, (str, Path)):
        label = name or str(source)
        try:
            with open(source, "rb") as fh:
                return _load(fh, label, resolve)
        except OSError as exc:
            raise ModelFileError(f"{label}: cannot read the file ({exc.strerror or exc})") from None
    if isinstance(source, (bytes, bytearray)):
        return _load(io.BytesIO(source), name or "pickle", resolve)
    return _load(source, name or getattr(source, "name", "pickle"), resolve)


def _load(fh: BinaryIO, label: str, resolve: bool) -> Any:
    try:
        obj = RestrictedUnpickler(fh, encoding="latin1").load()
    except UnsafePickleError as exc:
        raise UnsafePickleError(f"{label}: {exc}") from None
    except ModelFileError:
        raise
    except Exception as exc:  # corrupt / truncated pickles raise many different types
        raise ModelFileError(f"{label}: not a readable pickle ({type(exc).__name__}: {exc})") from None
    if not resolve:
        return obj
    if isinstance(obj, dict):
        return {k: to_plain(v, f"{label}: key {k!r}") for k, v in obj.items()}
    return to_plain(obj, label)
