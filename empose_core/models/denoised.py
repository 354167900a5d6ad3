"""An LGD model whose missing sensors are filled in by a denoiser (docs/two-stage.md).

The LGD RNN fits the body to the sensors it has: a sensor missing in a frame drops out of the
reconstruction loss whose gradient drives its steps, so nothing holds that limb but the network's
initial estimate. The two-stage denoiser infers the whole body from the remaining sensors and their
history. :class:`DenoisedEstimator` combines the two: per frame the denoiser's estimate is rendered
as virtual sensors (with the primary's renderer and the subject's offsets, in the normalised frame),
and each missing sensor of the primary's is replaced *in the reconstruction loss* by that virtual
reading at weight ``w`` (a measured sensor has weight 1). The primary's network inputs stay as
trained (zero-filled, mask False), so on frames with every sensor present the result is the
primary's own (but for the shape, which is averaged over frames), and no weight is retrained.

``w`` = 0.5 (:data:`DEFAULT_FILL_WEIGHT`) was chosen on the seed-99 validation set with dropouts
(0.25 / 0.35 / 0.5 / 0.7 / 1 / 2 gave 15.30 / 15.21 / 15.18 / 15.26 / 15.61 / 17.03 mm on its frames
with a missing sensor, filled in from two_stage_12, against 16.06 mm without; docs/two-stage.md).

A model spec ``PRIMARY+DENOISER`` (optionally ``PRIMARY+DENOISER@W``), e.g.
``lgd_rnn_12+two_stage_12``, names the combination wherever ``empose eval`` takes a model
(:func:`parse_spec`, :func:`load_denoised`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from empose_core.errors import InputError
from empose_core.models.lgd import POSE_DIM, SHAPE_DIM

#: Weight of a substituted reading in the reconstruction loss (validation-chosen; module docstring).
DEFAULT_FILL_WEIGHT = 0.5


def check_fill_weight(weight: Any, what: str = "fill weight") -> float:
    """``weight`` as a float in [0, 1]; InputError naming ``what`` otherwise."""
    if isinstance(weight, bool) or not isinstance(weight, (int, float)) or math.isnan(weight) \
            or not 0.0 <= weight <= 1.0:
        raise InputError(f"{what} must be a number in [0, 1], got {weight!r}")
    return float(weight)


@dataclass(frozen=True)
class DenoisedConfig:
    """The config face of a :class:`DenoisedEstimator` (what evaluation reads of ``estimator.cfg``)."""

    primary: Any        # ModelConfig of the LGD model
    denoiser: Any       # ModelConfig of the denoiser
    weight: float
    kind: str = "denoised"

    @property
    def sensors(self):
        return self.primary.sensors

    @property
    def num_sensors(self) -> int:
        return self.primary.num_sensors

    @property
    def normalisation(self) -> str:
        return self.primary.normalisation

    @property
    def is_offline_only(self) -> bool:
        return bool(self.primary.is_offline_only or self.denoiser.is_offline_only)

    @property
    def is_lgd(self) -> bool:
        return self.primary.is_lgd

    @property
    def is_pose_model(self) -> bool:
        return True


class DenoisedEstimator(nn.Module):
    """``primary`` (an LGD :class:`~empose_core.models.estimator.Estimator`) fitted to its measured sensors
    plus, for missing ones, the virtual sensors of ``denoiser``'s estimate at ``weight`` (module docstring).

    ``forward(batch, state)`` takes and returns what :meth:`Estimator.forward` does; ``state`` is the pair
    (primary state, denoiser state); the output adds ``denoiser``: its ``theta`` / ``beta``.

    Raises:
        InputError: a primary that is not an LGD model with gradient inputs, a denoiser that is not a pose
            model, different normalisations, or a weight outside [0, 1].
    """

    def __init__(self, primary, denoiser, weight: float = DEFAULT_FILL_WEIGHT):
        super().__init__()
        pc, dc = primary.cfg, denoiser.cfg
        if not getattr(pc, "is_lgd", False) or not getattr(pc, "use_gradient", False):
            raise InputError(f"denoised model: the primary must be an LGD model that fits its sensors (lgd_rnn / lgd "
                             f"with use_gradient), got kind {getattr(pc, 'kind', '?')!r}")
        if not getattr(dc, "is_pose_model", False) or getattr(dc, "kind", None) == "denoised":
            raise InputError(f"denoised model: the denoiser must be a learned pose estimator (e.g. two_stage_12), got "
                             f"kind {getattr(dc, 'kind', '?')!r}")
        if pc.normalisation != dc.normalisation:
            raise InputError(f"denoised model: the primary uses {pc.normalisation!r} normalisation and the denoiser "
                             f"{dc.normalisation!r}; both must use the same")
        self.primary = primary
        self.denoiser = denoiser
        self.weight = check_fill_weight(weight, "denoised model: the fill weight")
        self.cfg = DenoisedConfig(pc, dc, self.weight)

    @property
    def body_model(self):
        return self.primary.body_model

    @property
    def active(self) -> tuple[int, ...]:
        return self.primary.active

    @property
    def num_parameters(self) -> int:
        return self.primary.num_parameters + self.denoiser.num_parameters

    def forward(self, batch: dict[str, torch.Tensor], state=None) -> dict[str, Any]:
        ps, ds = (None, None) if state is None else state
        d = self.denoiser(batch, ds)
        theta, beta = d["theta"].detach(), d["beta"].detach()
        n, t = theta.shape[:2]
        off_t, off_r = self.primary._offsets_rows(d["inputs"], n, t)  # the batch's offsets, as prepared
        with torch.no_grad():
            p, r, _, _ = self.primary.renderer(theta.reshape(n * t, POSE_DIM), beta.reshape(n * t, SHAPE_DIM),
                                               off_t, off_r)
        fill = {"positions": p.reshape(n, t, *p.shape[1:]), "rotations": r.reshape(n, t, *r.shape[1:]),
                "weight": self.weight}
        out = self.primary({**batch, "fill": fill}, ps)
        out["state"] = (out["state"], d["state"])
        out["denoiser"] = {"theta": theta, "beta": beta}
        return out


def parse_spec(name: str) -> tuple[str, str, float] | None:
    """``'PRIMARY+DENOISER[@W]'`` -> (primary, denoiser, weight); None for any other model name.

    Raises:
        InputError: an empty part or a weight that is not a number."""
    text = str(name)
    if "+" not in text:
        return None
    primary, _, rest = text.partition("+")
    denoiser, at, w = rest.rpartition("@") if "@" in rest else (rest, "", "")
    if not primary or not denoiser:
        raise InputError(f"--model {text!r}: a denoised model is PRIMARY+DENOISER[@WEIGHT], e.g. "
                         "lgd_rnn_12+two_stage_12 or lgd_rnn_12+two_stage_12@0.5")
    try:
        weight = float(w) if at else DEFAULT_FILL_WEIGHT
    except ValueError:
        raise InputError(f"--model {text!r}: the fill weight after '@' must be a number in [0, 1], got {w!r}") from None
    return primary, denoiser, weight


def load_denoised(primary, denoiser, weight: float = DEFAULT_FILL_WEIGHT, device="cpu"
                  ) -> tuple[DenoisedEstimator, dict[str, Any]]:
    """A :class:`DenoisedEstimator` of two checkpoints (directories, shipped names or loaded Estimators)
    and an info dict (``path`` None, ``primary`` / ``denoiser`` the checkpoints' infos, ``weight``)."""
    from empose_core.models.checkpoint import load_checkpoint

    def load(m):
        if isinstance(m, nn.Module):
            return m, {"path": None}
        return load_checkpoint(m, device=device)

    (p, p_info), (d, d_info) = load(primary), load(denoiser)
    est = DenoisedEstimator(p, d, weight)
    est.eval()
    return est, {"path": None, "primary": p_info, "denoiser": d_info, "weight": est.weight}
