"""Checkpoints: a directory with safetensors weights and JSON metadata; no pickles anywhere.

Layout of a checkpoint directory::

    model.safetensors        the network's state_dict (``Estimator.state_dict()``: keys ``net.*``),
                             float32, or float16 for shipping (loaded back as float32)
    config.json              format tag/version, empose version, the model config, the data config
                             (and optionally the whole experiment config), a training summary,
                             parameter count, dtype and sha256 of model.safetensors
    train_state.safetensors  (resumable checkpoints only) optimizer tensors, RNG states ...
    train_state.json         ... and the rest of the resume state (step, RNG/stream states)

The body model is never stored (licence; reference-spec 10.13): config.json names it
(``model.body_model``) and records the sha256 of its file, and loading rebuilds it.

Names: :func:`load_checkpoint` accepts a directory or the name of a shipped checkpoint, resolved
to ``empose_core/assets/models/<name>/`` (installed as package data by setup.py).
"""
from __future__ import annotations

import hashlib
import json
import os
import shutil
import time
from pathlib import Path
from typing import Any

import torch

from empose_core.errors import EmposeError, ModelFileError

CHECKPOINT_FORMAT = "empose-checkpoint"
FORMAT_VERSION = 1
WEIGHTS_FILE = "model.safetensors"
CONFIG_FILE = "config.json"
TRAIN_STATE_FILE = "train_state.safetensors"
TRAIN_STATE_JSON = "train_state.json"
#: Where shipped (default) checkpoints live: ``empose_core/assets/models/<name>/``.
SHIPPED_MODELS_DIR: Path = Path(__file__).resolve().parent.parent / "assets" / "models"
WEIGHT_DTYPES = {"float32": torch.float32, "float16": torch.float16}


def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def shipped_checkpoints() -> list[str]:
    """Names of the checkpoints in :data:`SHIPPED_MODELS_DIR`."""
    if not SHIPPED_MODELS_DIR.is_dir():
        return []
    names = []
    for p in sorted(SHIPPED_MODELS_DIR.iterdir()):
        try:
            fmt = json.loads((p / CONFIG_FILE).read_text()).get("format")
        except (OSError, ValueError, AttributeError):
            continue  # not a checkpoint folder (or unreadable): other assets live here too
        if fmt == CHECKPOINT_FORMAT:
            names.append(p.name)
    return names


def resolve_checkpoint(path_or_name: str | os.PathLike) -> Path:
    """The checkpoint directory for a path or a shipped name.

    A directory path is returned as is; a run directory (``train`` output) resolves to its
    ``checkpoints/best`` (else ``checkpoints/last``); a bare name resolves to
    ``empose_core/assets/models/<name>/``.

    Raises:
        ModelFileError: nothing found (the message lists the shipped names).
    """
    p = Path(path_or_name).expanduser()
    if p.is_dir():
        if not (p / CONFIG_FILE).is_file():
            for sub in ("checkpoints/best", "checkpoints/last"):
                if (p / sub / CONFIG_FILE).is_file():
                    return p / sub
        return p
    name = str(path_or_name)
    if os.sep not in name and "/" not in name and (SHIPPED_MODELS_DIR / name).is_dir():
        return SHIPPED_MODELS_DIR / name
    if p.is_file():
        raise ModelFileError(f"{p}: a checkpoint is a directory (with {CONFIG_FILE} and {WEIGHTS_FILE}), "
                             "not a file; pass its folder")
    raise ModelFileError(f"checkpoint {name!r}: no such directory and no shipped checkpoint of that name "
                         f"(shipped: {shipped_checkpoints() or 'none'}, in {SHIPPED_MODELS_DIR})")


# ------------------------------------------------------------------------------------------------
# writing


def _atomic_dir_write(directory: Path, files: dict[str, bytes], keep: tuple[str, ...] = ()) -> None:
    """Write ``files`` into ``directory`` so that a crash never leaves a half-written checkpoint:
    everything goes to ``<dir>.tmp`` first, which then replaces the old directory. Files named in
    ``keep`` are carried over from the old directory when not rewritten."""
    directory = Path(directory)
    directory.parent.mkdir(parents=True, exist_ok=True)
    tmp = directory.with_name(directory.name + ".tmp")
    old = directory.with_name(directory.name + ".old")
    for d in (tmp, old):
        if d.exists():
            shutil.rmtree(d)
    tmp.mkdir()
    for name, data in files.items():
        (tmp / name).write_bytes(data)
    for name in keep:
        if name not in files and (directory / name).is_file():
            shutil.copy2(directory / name, tmp / name)
    if directory.exists():
        os.replace(directory, old)
    os.replace(tmp, directory)
    if old.exists():
        shutil.rmtree(old)


def _weights_bytes(state: dict[str, torch.Tensor], dtype: str) -> bytes:
    from safetensors.torch import save

    if dtype not in WEIGHT_DTYPES:
        raise EmposeError(f"checkpoint dtype must be one of {list(WEIGHT_DTYPES)}, got {dtype!r}")
    target = WEIGHT_DTYPES[dtype]
    out = {}
    for k, v in state.items():
        v = v.detach().cpu()
        if v.is_floating_point():
            v = v.to(target)
        out[k] = v.contiguous().clone()
    return save(out, metadata={"format": CHECKPOINT_FORMAT})


def checkpoint_files(estimator, *, data: Any = None, config: dict[str, Any] | None = None,
                     training: dict[str, Any] | None = None, dtype: str = "float32") -> dict[str, bytes]:
    """The bytes of ``model.safetensors`` and ``config.json`` for ``estimator`` (see the module docstring).

    Args:
        estimator: an :class:`~empose_core.models.estimator.Estimator`.
        data: the DataConfig it was trained with (dataclass or dict), or None.
        config: the whole experiment config (dict), or None.
        training: a JSON-able training summary (step, losses, best validation ...), or None.
        dtype: 'float32' (bit-exact) or 'float16' (shipping; about half the size).
    """
    from empose_core import __version__
    from empose_core.config import to_dict

    weights = _weights_bytes(estimator.state_dict(), dtype)
    bm = estimator.body_model
    meta = {
        "format": CHECKPOINT_FORMAT,
        "format_version": FORMAT_VERSION,
        "empose_version": __version__,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "model": to_dict(estimator.cfg),
        "data": to_dict(data) if data is not None and not isinstance(data, dict) else data,
        "config": config,
        "training": training or {},
        "parameter_count": estimator.num_parameters,
        "body_model": {"name": getattr(bm.data, "name", ""), "sha256": getattr(bm.data, "sha256", None)},
        "weights": {"file": WEIGHTS_FILE, "dtype": dtype, "sha256": sha256_bytes(weights),
                    "tensors": len(estimator.state_dict())},
    }
    return {WEIGHTS_FILE: weights, CONFIG_FILE: (json.dumps(meta, indent=2, default=str) + "\n").encode()}


def save_checkpoint(directory: str | os.PathLike, estimator, *, data: Any = None,
                    config: dict[str, Any] | None = None, training: dict[str, Any] | None = None,
                    dtype: str = "float32", train_state: dict[str, Any] | None = None) -> Path:
    """Write a checkpoint directory (atomically replacing an existing one); returns its path.

    ``train_state`` (a nested dict of tensors, numbers, strings, lists, tuples, dicts; see
    :func:`save_train_state`) makes the checkpoint resumable. Other arguments: :func:`checkpoint_files`.
    """
    files = checkpoint_files(estimator, data=data, config=config, training=training, dtype=dtype)
    if train_state is not None:
        files.update(train_state_files(train_state))
    _atomic_dir_write(Path(directory), files)
    return Path(directory)


def export_checkpoint(src: str | os.PathLike, dst: str | os.PathLike, dtype: str = "float16") -> Path:
    """Copy a checkpoint for shipping: weights converted to ``dtype``, no train state."""
    est, info = load_checkpoint(src)
    return save_checkpoint(dst, est, data=info.get("data"), config=info.get("config"),
                           training=info.get("training"), dtype=dtype)


# ------------------------------------------------------------------------------------------------
# reading


def read_checkpoint_config(path_or_name: str | os.PathLike) -> tuple[Path, dict[str, Any]]:
    """``(directory, config.json contents)``; ModelFileError if missing, not JSON or not a checkpoint."""
    d = resolve_checkpoint(path_or_name)
    f = d / CONFIG_FILE
    if not f.is_file():
        raise ModelFileError(f"{f}: missing; {d} is not an empose checkpoint directory")
    try:
        meta = json.loads(f.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{f}: not valid JSON ({exc})") from None
    fmt = meta.get("format") if isinstance(meta, dict) else None
    if fmt != CHECKPOINT_FORMAT:
        raise ModelFileError(f"{f}: not an empose checkpoint config (format {fmt!r}, expected {CHECKPOINT_FORMAT!r})")
    if int(meta.get("format_version", 0)) > FORMAT_VERSION:
        raise ModelFileError(f"{f}: format_version {meta.get('format_version')} is newer than this empose "
                             f"supports ({FORMAT_VERSION}); upgrade empose")
    for key in ("model", "weights"):
        if not isinstance(meta.get(key), dict):
            raise ModelFileError(f"{f}: key {key!r} is missing or not a mapping")
    return d, meta


def _read_weights(d: Path, meta: dict[str, Any]) -> dict[str, torch.Tensor]:
    from safetensors.torch import load

    f = d / meta["weights"].get("file", WEIGHTS_FILE)
    if not f.is_file():
        raise ModelFileError(f"{f}: missing (config.json names it as the weights file)")
    raw = f.read_bytes()
    want = meta["weights"].get("sha256")
    if want and sha256_bytes(raw) != want:
        raise ModelFileError(f"{f}: sha256 {sha256_bytes(raw)[:16]}... does not match config.json "
                             f"({str(want)[:16]}...): the file is corrupted or was replaced")
    try:
        return load(raw)
    except Exception as exc:  # safetensors raises its own error types for truncated/garbled files
        raise ModelFileError(f"{f}: not a readable safetensors file ({type(exc).__name__}: {exc})") from None


def check_architecture(f: Path, state: dict[str, torch.Tensor], expected: dict[str, torch.Tensor],
                       what: str) -> None:
    """ModelFileError naming ``f``, the missing/unexpected keys and shape mismatches of ``state``
    against ``expected`` (a state_dict); ``what`` describes the expected architecture."""
    missing = sorted(set(expected) - set(state))
    unexpected = sorted(set(state) - set(expected))
    shapes = [f"{k} {tuple(state[k].shape)} in the file vs {tuple(expected[k].shape)} expected"
              for k in sorted(set(state) & set(expected)) if state[k].shape != expected[k].shape]
    if not (missing or unexpected or shapes):
        return
    parts = []

    def lst(xs):
        return ", ".join(xs[:6]) + (f" (+{len(xs) - 6} more)" if len(xs) > 6 else "")

    if missing:
        parts.append(f"missing keys {lst(missing)}")
    if unexpected:
        parts.append(f"unexpected keys {lst(unexpected)}")
    if shapes:
        parts.append(f"shape mismatches: {lst(shapes)}")
    raise ModelFileError(f"{f}: the weights do not fit the architecture ({what}): " + "; ".join(parts))


def load_checkpoint(path_or_name: str | os.PathLike, device: torch.device | str = "cpu",
                    body_model=None) -> tuple[Any, dict[str, Any]]:
    """Load a checkpoint directory or shipped name.

    Args:
        path_or_name: see :func:`resolve_checkpoint`.
        device: where the estimator (and its body model) goes.
        body_model: a BodyModel to use instead of the one named in config.json.
    Returns:
        ``(estimator, info)``: a float32 :class:`~empose_core.models.estimator.Estimator` in eval
        mode, and config.json's contents plus ``path`` (the directory).
    Raises:
        ModelFileError: missing/corrupted files, bad config, or weights of another architecture
            (naming the file and the mismatching keys/shapes).
    """
    from empose_core.config import from_dict
    from empose_core.models.config import ModelConfig
    from empose_core.models.estimator import build_estimator

    d, meta = read_checkpoint_config(path_or_name)
    try:
        cfg = from_dict(ModelConfig, meta["model"], prefix="model.")
    except EmposeError as exc:
        raise ModelFileError(f"{d / CONFIG_FILE}: bad model config: {exc}") from None
    state = _read_weights(d, meta)
    est = build_estimator(cfg, device=device, body_model=body_model)
    expected = est.state_dict()
    f = d / meta["weights"].get("file", WEIGHTS_FILE)
    check_architecture(f, state, expected, f"config.json: kind {cfg.kind}, {cfg.sensors} sensors")
    state = {k: (v.to(expected[k].dtype) if v.is_floating_point() else v) for k, v in state.items()}
    est.load_state_dict(state, strict=True)
    est.eval()
    info = dict(meta)
    info["path"] = str(d)
    return est, info


# ------------------------------------------------------------------------------------------------
# resume state: nested dicts/lists/tuples of tensors and JSON values, split into safetensors + JSON


def _split(obj: Any, tensors: dict[str, torch.Tensor], path: str) -> Any:
    if isinstance(obj, torch.Tensor):
        key = path or "t"
        tensors[key] = obj.detach().cpu().contiguous().clone()
        return {"__tensor__": key}
    if isinstance(obj, dict):
        if all(isinstance(k, str) for k in obj) and "__tensor__" not in obj:
            return {k: _split(v, tensors, f"{path}.{k}" if path else k) for k, v in obj.items()}
        return {"__items__": [[k, _split(v, tensors, f"{path}.{i}")] for i, (k, v) in enumerate(obj.items())]}
    if isinstance(obj, tuple):
        return {"__tuple__": [_split(v, tensors, f"{path}.{i}") for i, v in enumerate(obj)]}
    if isinstance(obj, list):
        return [_split(v, tensors, f"{path}.{i}") for i, v in enumerate(obj)]
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    try:  # numpy scalars
        return obj.item()
    except AttributeError:
        raise EmposeError(f"train state: cannot store a {type(obj).__name__} at {path!r}") from None


def _join(obj: Any, tensors: dict[str, torch.Tensor], f: Path) -> Any:
    if isinstance(obj, dict):
        if "__tensor__" in obj:
            key = obj["__tensor__"]
            if key not in tensors:
                raise ModelFileError(f"{f}: tensor {key!r} named in {TRAIN_STATE_JSON} is missing")
            return tensors[key]
        if "__tuple__" in obj:
            return tuple(_join(v, tensors, f) for v in obj["__tuple__"])
        if "__items__" in obj:
            return {(tuple(k) if isinstance(k, list) else k): _join(v, tensors, f) for k, v in obj["__items__"]}
        return {k: _join(v, tensors, f) for k, v in obj.items()}
    if isinstance(obj, list):
        return [_join(v, tensors, f) for v in obj]
    return obj


def train_state_files(state: dict[str, Any]) -> dict[str, bytes]:
    """The bytes of ``train_state.safetensors`` and ``train_state.json`` for a nested ``state``."""
    from safetensors.torch import save

    tensors: dict[str, torch.Tensor] = {}
    skeleton = _split(state, tensors, "")
    return {TRAIN_STATE_FILE: save(tensors), TRAIN_STATE_JSON: (json.dumps(skeleton) + "\n").encode()}


def save_train_state(directory: str | os.PathLike, state: dict[str, Any]) -> None:
    """Add (or replace) the resume state files in an existing checkpoint directory."""
    d = Path(directory)
    for name, data in train_state_files(state).items():
        tmp = d / (name + ".tmp")
        tmp.write_bytes(data)
        os.replace(tmp, d / name)


def load_train_state(directory: str | os.PathLike) -> dict[str, Any]:
    """The nested state saved by :func:`save_train_state` (ModelFileError if absent or damaged)."""
    from safetensors.torch import load

    d = resolve_checkpoint(directory)
    fj, ft = d / TRAIN_STATE_JSON, d / TRAIN_STATE_FILE
    for f in (fj, ft):
        if not f.is_file():
            raise ModelFileError(f"{f}: missing; {d} is not a resumable checkpoint (only 'last' checkpoints "
                                 "written during training carry the train state)")
    try:
        skeleton = json.loads(fj.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ModelFileError(f"{fj}: not valid JSON ({exc})") from None
    try:
        tensors = load(ft.read_bytes())
    except Exception as exc:
        raise ModelFileError(f"{ft}: not a readable safetensors file ({type(exc).__name__}: {exc})") from None
    return _join(skeleton, tensors, ft)
