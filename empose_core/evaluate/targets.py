"""The "Must show" numbers of issue #4 checked against computed evaluation results (PASS / FAIL / N/A).

The targets (on held-out synthetic subjects, frames without missing sensors, split ``avail``):

1. ``lgd_rnn`` with 12 sensors: MPJPE <= :data:`MPJPE_MAX_LGD_RNN_12` mm;
2. ``lgd_rnn`` with 12 sensors: MPJAE <= :data:`MPJAE_MAX_LGD_RNN_12` degrees;
3. ``lgd_rnn`` with 6 sensors: MPJPE <= :data:`MPJPE_MAX_LGD_RNN_6` mm;
4. / 5. for 6 and for 12 sensors, the paper's ordering on MPJPE: LGD RNN < BiRNN < ResNet;
6. / 7. for 6 and for 12 sensors: LGD RNN < the optimisation baseline on MPJPE.

Models are found by their role, ``(kind, sensors)`` of the evaluated model (``lgd_rnn``, ``birnn``,
``resnet``, ``optimisation``), not by label; the first model of a role counts (the detail says so
when there are more). A comparison uses the frames **both** models were evaluated on (a model run
with a frame stride or ``max_frames`` is compared on its frames only), see :func:`common_mpjpe`.
A target whose model is missing, or without evaluated frames, is ``N/A``, never PASS.

Units: MPJPE in mm, MPJAE in degrees (:mod:`empose_core.evaluate.metrics`).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from empose_core.errors import InputError

__all__ = ["MPJPE_MAX_LGD_RNN_12", "MPJAE_MAX_LGD_RNN_12", "MPJPE_MAX_LGD_RNN_6", "TARGET_SPLIT", "PASS", "FAIL",
           "NA", "ModelScore", "TargetResult", "check_targets", "common_mpjpe", "scores_from_evaluations",
           "targets_markdown"]

#: Issue #4 thresholds (mm, degrees).
MPJPE_MAX_LGD_RNN_12 = 35.0
MPJAE_MAX_LGD_RNN_12 = 15.0
MPJPE_MAX_LGD_RNN_6 = 45.0
#: The split of the targets: frames without a missing sensor.
TARGET_SPLIT = "avail"
PASS, FAIL, NA = "PASS", "FAIL", "N/A"

_NAMES = {"lgd_rnn": "LGD RNN", "birnn": "BiRNN", "resnet": "ResNet", "optimisation": "optimisation baseline"}


@dataclass(frozen=True)
class ModelScore:
    """One model's overall numbers on the target split.

    Attributes:
        label: the model's label in the tables.
        kind: model kind (``lgd_rnn``, ``birnn``, ``resnet``, ``optimisation``, ...).
        sensors: 6 or 12.
        mpjpe_mm: pooled MPJPE mean (mm); NaN when no frame was evaluated.
        mpjae_deg: pooled MPJAE mean (degrees); NaN when no frame was evaluated.
        frames: evaluated frames.
    """

    label: str
    kind: str
    sensors: int
    mpjpe_mm: float
    mpjae_deg: float
    frames: int


@dataclass(frozen=True)
class TargetResult:
    """One row of the Targets table: ``target`` (what is checked), ``measured`` (the numbers, text),
    ``status`` (:data:`PASS`, :data:`FAIL` or :data:`NA`), ``detail`` (models and frames used)."""

    target: str
    measured: str
    status: str
    detail: str


#: ``pair(label_a, label_b) -> (mpjpe_a, mpjpe_b, frames)`` on the frames both were evaluated on.
PairFn = Callable[[str, str], "tuple[float, float, int]"]


def _finite(v: float) -> bool:
    return v is not None and math.isfinite(v)


def _find(scores: Sequence[ModelScore], kind: str, sensors: int) -> tuple[ModelScore | None, int]:
    hits = [s for s in scores if s.kind == kind and int(s.sensors) == sensors]
    return (hits[0] if hits else None), len(hits)


def _who(s: ModelScore, count: int) -> str:
    more = f" (first of {count} {s.kind} {s.sensors}-sensor models)" if count > 1 else ""
    return f"`{s.label}`{more}"


def _threshold(scores, kind: str, sensors: int, metric: str, limit: float, unit: str) -> TargetResult:
    what = "MPJPE" if metric == "mpjpe_mm" else "MPJAE"
    target = f"{_NAMES[kind]} {sensors}: {what} <= {limit:g} {unit}"
    s, count = _find(scores, kind, sensors)
    if s is None:
        return TargetResult(target, "-", NA, f"no {kind} model with {sensors} sensors was evaluated")
    v = getattr(s, metric)
    if not _finite(v) or s.frames == 0:
        return TargetResult(target, "-", NA, f"{_who(s, count)}: no evaluated frames")
    return TargetResult(target, f"{v:.2f} {unit}", PASS if v <= limit else FAIL,
                        f"{_who(s, count)}, {s.frames:,} frames")


def _pair(pair: PairFn | None, a: ModelScore, b: ModelScore) -> tuple[float, float, int]:
    if pair is not None:
        return pair(a.label, b.label)
    if a.frames != b.frames:
        raise InputError(f"check_targets: {a.label!r} and {b.label!r} were evaluated on different frame counts "
                         f"({a.frames} vs {b.frames}); pass pair= to compare them on their common frames")
    return a.mpjpe_mm, b.mpjpe_mm, a.frames


def _ordering(scores, kinds: Sequence[str], sensors: int, pair: PairFn | None) -> TargetResult:
    target = f"{sensors} sensors: MPJPE " + " < ".join(_NAMES[k] for k in kinds)
    found = [_find(scores, k, sensors) for k in kinds]
    lacking = [k for k, (s, _) in zip(kinds, found) if s is None]
    if lacking:
        return TargetResult(target, "-", NA, "not evaluated: " + ", ".join(f"{k} {sensors}" for k in lacking))
    parts, ok, details = [], True, []
    for (a, ca), (b, cb) in zip(found[:-1], found[1:]):
        va, vb, n = _pair(pair, a, b)
        if n == 0 or not (_finite(va) and _finite(vb)):
            return TargetResult(target, "-", NA, f"`{a.label}` and `{b.label}` share no evaluated frames")
        ok = ok and va < vb
        parts.append(f"{va:.1f} {'<' if va < vb else '>='} {vb:.1f}")
        details.append(f"{_who(a, ca)} vs {_who(b, cb)} on {n:,} common frames")
    return TargetResult(target, "; ".join(parts) + " mm", PASS if ok else FAIL, "; ".join(details))


def check_targets(scores: Sequence[ModelScore], pair: PairFn | None = None) -> list[TargetResult]:
    """The issue #4 targets (module docstring), in order.

    Args:
        scores: the evaluated models' numbers on :data:`TARGET_SPLIT`.
        pair: gives two models' MPJPE on their common frames (:func:`common_mpjpe`); None = compare the
            overall numbers, allowed only when both have the same number of frames.

    Returns:
        one :class:`TargetResult` per target (7 rows).
    """
    rows = [_threshold(scores, "lgd_rnn", 12, "mpjpe_mm", MPJPE_MAX_LGD_RNN_12, "mm"),
            _threshold(scores, "lgd_rnn", 12, "mpjae_deg", MPJAE_MAX_LGD_RNN_12, "deg"),
            _threshold(scores, "lgd_rnn", 6, "mpjpe_mm", MPJPE_MAX_LGD_RNN_6, "mm")]
    rows += [_ordering(scores, ("lgd_rnn", "birnn", "resnet"), n, pair) for n in (6, 12)]
    rows += [_ordering(scores, ("lgd_rnn", "optimisation"), n, pair) for n in (6, 12)]
    return rows


def common_mpjpe(a: Any, b: Any, split: str = TARGET_SPLIT) -> tuple[float, float, int]:
    """Pooled MPJPE (mm) of two :class:`~empose_core.evaluate.protocol.ModelEvaluation` on the frames both
    evaluated in ``split`` (per sequence id, the intersection of their frame indices).

    Returns:
        ``(mpjpe_a, mpjpe_b, frames)``; NaNs and 0 when they share no frame.
    """
    pa, pb = [], []
    seq_b = {s.id: s for s in b.sequences}
    for sa in a.sequences:
        sb = seq_b.get(sa.id)
        if sb is None:
            continue
        ea, eb = sa.errors[split], sb.errors[split]
        _, ia, ib = np.intersect1d(ea.frame_indices, eb.frame_indices, assume_unique=True, return_indices=True)
        pa.append(ea.mpjpe_mm[ia])
        pb.append(eb.mpjpe_mm[ib])
    if not pa or sum(x.shape[0] for x in pa) == 0:
        return float("nan"), float("nan"), 0
    xa, xb = np.concatenate(pa), np.concatenate(pb)
    return float(xa.mean()), float(xb.mean()), int(xa.shape[0])


def scores_from_evaluations(results: Mapping[str, Any], split: str = TARGET_SPLIT) -> list[ModelScore]:
    """:class:`ModelScore` of each ``label -> ModelEvaluation`` on ``split``."""
    out = []
    for label, r in results.items():
        o = r.table(split).overall
        out.append(ModelScore(label=label, kind=str(r.model["kind"]), sensors=int(r.model["sensors"]),
                              mpjpe_mm=o.mpjpe_mm.mean, mpjae_deg=o.mpjae_deg.mean, frames=int(o.frames)))
    return out


def targets_markdown(rows: Sequence[TargetResult]) -> str:
    """The Targets table (Markdown): ``| # | target | measured | result | models and frames |``."""
    lines = ["| # | target | measured | result | models and frames |", "|---|---|---|---|---|"]
    for i, r in enumerate(rows, 1):
        status = f"**{r.status}**" if r.status in (PASS, FAIL) else r.status
        lines.append(f"| {i} | {r.target} | {r.measured} | {status} | {r.detail} |")
    return "\n".join(lines) + "\n"
