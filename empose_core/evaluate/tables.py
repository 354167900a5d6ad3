"""Result tables: per-sequence rows plus a pooled overall row, as text, CSV and JSON.

The text layout follows the reference README (reference-spec §7.3): ``#``, ``sequence (frames)``,
MPJPE, std, PA-MPJPE, std, MPJAE, std, and a last row "Overall average". MPJPE/PA-MPJPE are in mm,
MPJAE in degrees, jitter in m/s^3. The overall row is pooled over all evaluated (frame, joint)
entries of all sequences (frame-weighted), never the mean of the per-sequence rows, so a table is
built from :class:`~empose_core.evaluate.metrics.PoseErrors`, not from per-sequence summaries.
"""
from __future__ import annotations

import csv
import io
import json
import math
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

from empose_core.errors import InputError
from empose_core.evaluate.metrics import PoseErrors, concatenate_errors, summarise

__all__ = ["MetricSummary", "SequenceResult", "MetricsTable", "comparison_table", "METRIC_KEYS",
           "METRIC_UNITS", "OVERALL_NAME"]

#: Metric keys in table order, and their units.
METRIC_KEYS: tuple[str, ...] = ("mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg", "jitter")
METRIC_UNITS: dict[str, str] = {"mpjpe_mm": "mm", "pa_mpjpe_mm": "mm", "mpjae_deg": "deg",
                                "jitter": "m/s^3", "gt_jitter": "m/s^3"}
_HEADERS = {"mpjpe_mm": "MPJPE", "pa_mpjpe_mm": "PA-MPJPE", "mpjae_deg": "MPJAE",
            "jitter": "jitter", "gt_jitter": "GT jitter"}
OVERALL_NAME = "Overall average"


@dataclass(frozen=True)
class MetricSummary:
    """Pooled mean and std (ddof 0) of one metric; both NaN when no entries were evaluated."""

    mean: float
    std: float

    def to_dict(self) -> dict[str, float | None]:
        """``{"mean": ..., "std": ...}``; NaN becomes None so that the dict is valid JSON."""
        return {"mean": _json_float(self.mean), "std": _json_float(self.std)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any] | None, what: str = "metric") -> "MetricSummary | None":
        if d is None:
            return None
        try:
            return cls(_float(d["mean"]), _float(d["std"]))
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{what}: expected {{'mean': number, 'std': number}}, got {d!r}") from None


def _float(v) -> float:
    return float("nan") if v is None else float(v)


def _json_float(v: float) -> float | None:
    return None if v is None or not math.isfinite(v) else float(v)


@dataclass(frozen=True)
class SequenceResult:
    """Summary of one sequence (or of the pooled overall row).

    Attributes:
        name: sequence id (e.g. ``0402_arms_M``) or ``OVERALL_NAME``.
        frames: number of evaluated frames (after the frame mask).
        total_frames: frames before masking, or None if unknown.
        mpjpe_mm, pa_mpjpe_mm, mpjae_deg: pooled summaries.
        jitter, gt_jitter: pooled jitter summaries in m/s^3, or None when not computed.
    """

    name: str
    frames: int
    mpjpe_mm: MetricSummary
    pa_mpjpe_mm: MetricSummary
    mpjae_deg: MetricSummary
    jitter: MetricSummary | None = None
    gt_jitter: MetricSummary | None = None
    total_frames: int | None = None

    @classmethod
    def from_errors(cls, name: str, errors: PoseErrors) -> "SequenceResult":
        s = errors.summary()

        def ms(key: str) -> MetricSummary | None:
            v = s[key]
            return None if v is None else MetricSummary(*v)

        return cls(name=name, frames=errors.frames, mpjpe_mm=ms("mpjpe_mm"),
                   pa_mpjpe_mm=ms("pa_mpjpe_mm"), mpjae_deg=ms("mpjae_deg"), jitter=ms("jitter"),
                   gt_jitter=ms("gt_jitter"), total_frames=errors.total_frames)

    def metric(self, key: str) -> MetricSummary | None:
        if key not in METRIC_UNITS:
            raise InputError(f"metric: unknown metric {key!r}, expected one of {list(METRIC_UNITS)}")
        return getattr(self, key)

    def to_dict(self) -> dict[str, Any]:
        """``{"mpjpe_mm": {"mean", "std"}, "pa_mpjpe_mm": ..., "mpjae_deg": ..., "jitter": ... | None,
        "gt_jitter": ... | None, "frames": int, "total_frames": int | None}``."""
        d: dict[str, Any] = {}
        for k in (*METRIC_KEYS, "gt_jitter"):
            v = getattr(self, k)
            d[k] = None if v is None else v.to_dict()
        d["frames"] = int(self.frames)
        d["total_frames"] = None if self.total_frames is None else int(self.total_frames)
        return d

    @classmethod
    def from_dict(cls, name: str, d: Mapping[str, Any]) -> "SequenceResult":
        try:
            return cls(name=name, frames=int(d["frames"]),
                       mpjpe_mm=MetricSummary.from_dict(d["mpjpe_mm"], f"{name}.mpjpe_mm"),
                       pa_mpjpe_mm=MetricSummary.from_dict(d["pa_mpjpe_mm"], f"{name}.pa_mpjpe_mm"),
                       mpjae_deg=MetricSummary.from_dict(d["mpjae_deg"], f"{name}.mpjae_deg"),
                       jitter=MetricSummary.from_dict(d.get("jitter"), f"{name}.jitter"),
                       gt_jitter=MetricSummary.from_dict(d.get("gt_jitter"), f"{name}.gt_jitter"),
                       total_frames=None if d.get("total_frames") is None else int(d["total_frames"]))
        except KeyError as exc:
            raise InputError(f"{name}: results dict lacks key {exc}") from None


def _fmt(v: float, digits: int) -> str:
    return "nan" if not math.isfinite(v) else f"{v:.{digits}g}"


@dataclass
class MetricsTable:
    """Per-sequence results plus the pooled overall row.

    Build it with :meth:`from_errors`; render with :meth:`to_text`, :meth:`to_csv`,
    :meth:`to_dict` / :meth:`to_json`.

    Attributes:
        sequences: one :class:`SequenceResult` per sequence, in the given order.
        overall: the pooled row (name ``OVERALL_NAME``).
        model: optional model label (used by :func:`comparison_table`).
        split: the frame split the errors were computed on ('all', 'avail', 'miss') or None.
    """

    sequences: list[SequenceResult]
    overall: SequenceResult
    model: str | None = None
    split: str | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    @classmethod
    def from_errors(cls, errors: Mapping[str, PoseErrors] | Iterable[tuple[str, PoseErrors]],
                    model: str | None = None, split: str | None = None) -> "MetricsTable":
        """Table from each sequence's :class:`PoseErrors`; the overall row pools all entries."""
        items = list(errors.items()) if isinstance(errors, Mapping) else list(errors)
        if not items:
            raise InputError("errors: no sequences given")
        names = [n for n, _ in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise InputError(f"errors: duplicate sequence names {dup}")
        for n, e in items:
            if not isinstance(e, PoseErrors):
                raise InputError(f"errors[{n!r}]: expected PoseErrors, got {type(e).__name__}")
        rows = [SequenceResult.from_errors(n, e) for n, e in items]
        overall = SequenceResult.from_errors(OVERALL_NAME, concatenate_errors([e for _, e in items]))
        return cls(sequences=rows, overall=overall, model=model, split=split)

    # ----------------------------------------------------------------------------------------
    def _has(self, key: str) -> bool:
        return all(getattr(r, key) is not None for r in [*self.sequences, self.overall])

    def _columns(self, include_jitter: bool | None) -> list[str]:
        cols = ["mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg"]
        jit = self._has("jitter") if include_jitter is None else include_jitter
        if jit:
            if not self._has("jitter"):
                raise InputError("include_jitter: jitter was not computed for every sequence "
                                 "(pass fps to pose_metrics)")
            cols.append("jitter")
            if self._has("gt_jitter"):
                cols.append("gt_jitter")
        return cols

    def to_text(self, digits: int = 6, include_jitter: bool | None = None) -> str:
        """Fixed-width text in the reference README layout.

        Args:
            digits: significant digits (the reference prints 6).
            include_jitter: add jitter (mean, std) and GT jitter columns; None = when computed.
        """
        cols = self._columns(include_jitter)
        header = ["#", "sequence (frames)"]
        for c in cols:
            header += [_HEADERS[c], "std"]
        header.append("eval frames")
        rows: list[list[str]] = []
        for i, r in enumerate([*self.sequences, self.overall]):
            n = r.total_frames if r.total_frames is not None else r.frames
            row = [str(i), f"{r.name} ({n})"]
            for c in cols:
                m = getattr(r, c)
                row += [_fmt(m.mean, digits), _fmt(m.std, digits)]
            row.append(str(r.frames))
            rows.append(row)
        widths = [max(len(x[k]) for x in [header, *rows]) for k in range(len(header))]

        def line(cells: list[str]) -> str:
            out = [cells[0].rjust(widths[0]), cells[1].ljust(widths[1])]
            out += [c.rjust(w) for c, w in zip(cells[2:], widths[2:])]
            return "  ".join(out).rstrip()

        lines = []
        title = " ".join(x for x in [self.model and f"model: {self.model}",
                                      self.split and f"split: {self.split}"] if x)
        if title:
            lines.append(title)
        lines.append(line(header))
        lines += [line(r) for r in rows]
        units = ", ".join(f"{_HEADERS[c]} [{METRIC_UNITS[c]}]" for c in cols)
        lines.append(f"units: {units}; std = pooled over (frame, joint) entries, ddof 0; "
                     "(frames) = frames before masking")
        return "\n".join(lines) + "\n"

    def to_csv(self) -> str:
        """CSV with header ``sequence,frames,total_frames,<metric>_mean,<metric>_std,...``; metrics
        not computed are empty cells. The last row is ``Overall average``."""
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        keys = [*METRIC_KEYS, "gt_jitter"]
        w.writerow(["sequence", "frames", "total_frames",
                    *[f"{k}_{s}" for k in keys for s in ("mean", "std")]])
        for r in [*self.sequences, self.overall]:
            cells: list[Any] = [r.name, r.frames, "" if r.total_frames is None else r.total_frames]
            for k in keys:
                m = getattr(r, k)
                cells += ["", ""] if m is None else [repr(float(m.mean)), repr(float(m.std))]
            w.writerow(cells)
        return buf.getvalue()

    def to_dict(self) -> dict[str, Any]:
        """JSON-able dict: the overall row's keys (``mpjpe_mm``, ``pa_mpjpe_mm``, ``mpjae_deg``,
        ``jitter``, ``gt_jitter`` each ``{"mean", "std"}`` or None; ``frames``; ``total_frames``),
        plus ``sequences`` (name -> the same keys, in table order), ``units``, ``model``, ``split``.
        NaN (no evaluated frames) is written as None."""
        d = self.overall.to_dict()
        d["sequences"] = {r.name: r.to_dict() for r in self.sequences}
        d["units"] = dict(METRIC_UNITS)
        d["model"] = self.model
        d["split"] = self.split
        if self.meta:
            d["meta"] = dict(self.meta)
        return d

    def to_json(self, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "MetricsTable":
        """Inverse of :meth:`to_dict` (e.g. to compare saved results)."""
        if not isinstance(d, Mapping) or "sequences" not in d:
            raise InputError("results: expected a dict with a 'sequences' key (MetricsTable.to_dict)")
        seqs = [SequenceResult.from_dict(n, v) for n, v in d["sequences"].items()]
        return cls(sequences=seqs, overall=SequenceResult.from_dict(OVERALL_NAME, d),
                   model=d.get("model"), split=d.get("split"), meta=dict(d.get("meta") or {}))


def comparison_table(tables: Mapping[str, MetricsTable] | Sequence[MetricsTable], digits: int = 1,
                     include_jitter: bool | None = None, fmt: str = "markdown") -> str:
    """Several models side by side, one row each (paper Table 2 style): "mean ± std" of the
    overall rows.

    Args:
        tables: label -> table, or a sequence of tables labelled by their ``model`` attribute.
        digits: decimals (the paper prints 1).
        include_jitter: add a jitter column; None = when every table has it.
        fmt: ``'markdown'`` (a Markdown table, readable as text) or ``'csv'``.
    """
    if isinstance(tables, Mapping):
        items = list(tables.items())
    else:
        items = [(t.model or f"model {i}", t) for i, t in enumerate(tables)]
    if not items:
        raise InputError("tables: no tables to compare")
    for label, t in items:
        if not isinstance(t, MetricsTable):
            raise InputError(f"tables[{label!r}]: expected MetricsTable, got {type(t).__name__}")
    if fmt not in ("markdown", "csv"):
        raise InputError(f"fmt: unknown format {fmt!r}, expected 'markdown' or 'csv'")
    keys = ["mpjpe_mm", "pa_mpjpe_mm", "mpjae_deg"]
    has_jit = all(t.overall.jitter is not None for _, t in items)
    if include_jitter and not has_jit:
        raise InputError("include_jitter: not every table has jitter")
    if has_jit if include_jitter is None else include_jitter:
        keys.append("jitter")

    def pm(m: MetricSummary) -> str:
        if not math.isfinite(m.mean):
            return "nan"
        return f"{m.mean:.{digits}f} ± {m.std:.{digits}f}"

    if fmt == "csv":
        buf = io.StringIO()
        w = csv.writer(buf, lineterminator="\n")
        w.writerow(["model", "frames", *[f"{k}_{s}" for k in keys for s in ("mean", "std")]])
        for label, t in items:
            o = t.overall
            w.writerow([label, o.frames, *[repr(float(getattr(getattr(o, k), s)))
                                          for k in keys for s in ("mean", "std")]])
        return buf.getvalue()

    header = ["model", *[f"{_HEADERS[k]} [{METRIC_UNITS[k]}]" for k in keys], "frames"]
    rows = [[label, *[pm(getattr(t.overall, k)) for k in keys], str(t.overall.frames)]
            for label, t in items]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]

    def line(cells: list[str]) -> str:
        return "| " + " | ".join(c.ljust(w) for c, w in zip(cells, widths)) + " |"

    sep = "|" + "|".join("-" * (w + 2) for w in widths) + "|"
    return "\n".join([line(header), sep, *[line(r) for r in rows]]) + "\n"
