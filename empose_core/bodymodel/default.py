"""The embedded default body model: ``empose_core/assets/body/default_body.npz``.

An Anny-derived model (Apache-2.0 code, CC0 MakeHuman/MPFB2 data; see the LICENSE/NOTICE next to
the file) in the SMPL-H npz layout: 52 joints, 16 shape components (PCA betas ~ N(0, 1), *not*
SMPL betas), T-pose, SMPL axes, zero posedirs, plus the keys ``model_name`` and ``joint_names``.
Its topology differs from SMPL's: SMPL vertex ids do not transfer to it.
"""
from __future__ import annotations

import functools
import os
from pathlib import Path

import torch

from empose_core.bodymodel.files import BodyModelData, load_body_model_file
from empose_core.bodymodel.model import BodyModel
from empose_core.errors import ModelFileError

DEFAULT_BODY_MODEL_PATH: Path = Path(__file__).resolve().parent.parent / "assets" / "body" / "default_body.npz"


@functools.lru_cache(maxsize=1)
def load_default_body_model_data() -> BodyModelData:
    """The default model's arrays (cached; read-only numpy). Raises ModelFileError if the file is missing."""
    if not DEFAULT_BODY_MODEL_PATH.is_file():
        raise ModelFileError(f"{DEFAULT_BODY_MODEL_PATH}: the embedded default body model is missing "
                             "(regenerate it with tools/make_default_body_model.py, or pass --model PATH)")
    return load_body_model_file(DEFAULT_BODY_MODEL_PATH)


@functools.lru_cache(maxsize=8)
def _cached_default(num_betas: int, dtype: torch.dtype, device: str) -> BodyModel:
    return BodyModel(load_default_body_model_data(), num_betas=num_betas, dtype=dtype, device=device)


def default_body_model(num_betas: int = 10, dtype: torch.dtype = torch.float32,
                       device: torch.device | str = "cpu") -> BodyModel:
    """A cached BodyModel of the default file; the same instance is shared, do not move or modify it."""
    return _cached_default(num_betas, dtype, str(torch.device(device)))


def load_body_model_data(model: str | os.PathLike | None = "default") -> BodyModelData:
    """``'default'`` / None -> the embedded default; anything else is a path for load_body_model_file."""
    if model is None or (isinstance(model, str) and model == "default"):
        return load_default_body_model_data()
    return load_body_model_file(model)
