"""PNG plots of evaluation results (matplotlib, headless Agg canvas; no pyplot, no display).

Three pictures, each for one model or several side by side:

* :func:`plot_error_per_action`: bars of the MPJPE (mm) per canonical EM-POSE action, one bar
  group per action with one bar per model, error bars = pooled std;
* :func:`plot_error_over_time`: the per-frame MPJPE (mm, mean over the 20 MPJPE joints) of one
  sequence against time, one line per model, frames with a missing sensor shaded;
* :func:`plot_per_joint_error`: bars of the MPJPE (mm) per joint over the 20 MPJPE joints.

The low-level functions take plain numbers; :func:`write_evaluation_plots` draws all three from
:class:`~empose_core.evaluate.protocol.ModelEvaluation` results. matplotlib is imported inside the
functions, so importing this module costs nothing.
"""
from __future__ import annotations

import math
import os
from pathlib import Path
from typing import TYPE_CHECKING, Mapping, Sequence

import numpy as np

from empose_core.data.empose_format import CANONICAL_ACTIONS
from empose_core.errors import InputError

if TYPE_CHECKING:
    from empose_core.evaluate.protocol import ModelEvaluation

__all__ = ["plot_error_per_action", "plot_error_over_time", "plot_per_joint_error", "write_evaluation_plots",
           "PLOT_FILES"]

#: File names written by :func:`write_evaluation_plots`.
PLOT_FILES: dict[str, str] = {"per_action": "error_per_action.png", "over_time": "error_over_time_{seq}.png",
                              "per_joint": "error_per_joint.png"}

_COLORS = ("#1f5fbf", "#c8302c", "#1a9a3a", "#d08a00", "#7a3fb0", "#2aa6b8", "#8c564b", "#e377c2",
           "#555555", "#9aa000")


def _figure(width: float, height: float, dpi: int):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: str | os.PathLike) -> Path:
    out = Path(path)
    if out.suffix.lower() != ".png":
        raise InputError(f"{out}: plots are written as .png files")
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(out, format="png", metadata={"Software": None})
    return out


def _grouped_bars(ax, groups: Sequence[str], values: Mapping[str, Sequence[float]],
                  errors: Mapping[str, Sequence[float]] | None) -> None:
    n = max(1, len(values))
    width = 0.8 / n
    x = np.arange(len(groups))
    for k, (label, vals) in enumerate(values.items()):
        v = np.asarray(vals, dtype=np.float64)
        err = None if errors is None else np.asarray(errors[label], dtype=np.float64)
        if err is not None:  # upper bars only: an error cannot go below 0
            err = np.vstack([np.zeros_like(err), np.where(np.isfinite(err), err, 0.0)])
        ax.bar(x + (k - (n - 1) / 2) * width, np.where(np.isfinite(v), v, 0.0), width, yerr=err,
               label=label, color=_COLORS[k % len(_COLORS)], capsize=2 if err is not None else 0,
               error_kw={"elinewidth": 0.8, "alpha": 0.7})
    ax.set_xticks(x)
    ax.set_xticklabels(groups, rotation=35, ha="right", fontsize=8)
    ax.grid(axis="y", alpha=0.3)
    ax.set_axisbelow(True)
    ax.legend(fontsize=8)


def _check_models(values: Mapping[str, object], what: str) -> None:
    if not values:
        raise InputError(f"{what}: no models to plot")


def plot_error_per_action(per_action: Mapping[str, Mapping[str, tuple[float, float]]], path: str | os.PathLike,
                          title: str | None = None, ylabel: str = "MPJPE [mm]", dpi: int = 110) -> Path:
    """Bars of an error per action, one bar group per action and one bar per model.

    Args:
        per_action: model label -> {action: (mean, std)}. Actions are ordered as
            :data:`~empose_core.data.empose_format.CANONICAL_ACTIONS`, unknown ones after them in order
            of appearance; a model without an action gets no bar there.
        path: the PNG to write (parent folders are created).
        title, ylabel: texts; dpi: resolution.

    Returns:
        the path written.
    """
    _check_models(per_action, "plot_error_per_action")
    seen: list[str] = []
    for d in per_action.values():
        seen += [a for a in d if a not in seen]
    actions = [a for a in CANONICAL_ACTIONS if a in seen] + [a for a in seen if a not in CANONICAL_ACTIONS]
    if not actions:
        raise InputError("plot_error_per_action: no actions to plot")
    nan = (math.nan, math.nan)
    means = {m: [d.get(a, nan)[0] for a in actions] for m, d in per_action.items()}
    stds = {m: [d.get(a, nan)[1] for a in actions] for m, d in per_action.items()}
    fig = _figure(min(14.0, max(6.0, 0.75 * len(actions) * max(1, len(per_action)) ** 0.5 + 2)), 4.0, dpi)
    ax = fig.subplots()
    _grouped_bars(ax, [a.replace("_", " ") for a in actions], means, stds)
    ax.set_ylabel(ylabel)
    ax.set_title(title or "error per action (bars: mean, whiskers: + pooled std)", fontsize=10)
    return _save(fig, path)


def plot_error_over_time(series: Mapping[str, tuple[np.ndarray, np.ndarray]], missing: np.ndarray,
                         path: str | os.PathLike, fps: float | None = None, title: str | None = None,
                         ylabel: str = "MPJPE [mm]", dpi: int = 110) -> Path:
    """Per-frame error of one sequence over time, frames with a missing sensor shaded.

    Args:
        series: model label -> ``(frame indices (N,), per-frame error (N,))``; frames absent from a
            model's indices are gaps in its line.
        missing: ``(F,)`` bool, frames in which at least one sensor is missing (shaded grey).
        path: the PNG to write.
        fps: frame rate (Hz) for a time axis in seconds; None = frame numbers.
        title, ylabel, dpi: as :func:`plot_error_per_action`.

    Returns:
        the path written.
    """
    _check_models(series, "plot_error_over_time")
    miss = np.asarray(missing, dtype=bool).reshape(-1)
    f = miss.shape[0]
    scale = 1.0 / fps if fps else 1.0
    fig = _figure(10.0, 3.6, dpi)
    ax = fig.subplots()
    # shaded spans of consecutive missing frames (one patch per run, not per frame)
    if miss.any():
        d = np.diff(np.concatenate([[0], miss.astype(np.int8), [0]]))
        starts, stops = np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]
        for k, (a, b) in enumerate(zip(starts, stops)):
            ax.axvspan((a - 0.5) * scale, (b - 0.5) * scale, color="0.82", lw=0,
                       label="sensor missing" if k == 0 else None, zorder=0)
    for k, (label, (idx, err)) in enumerate(series.items()):
        idx = np.asarray(idx, dtype=np.int64)
        err = np.asarray(err, dtype=np.float64)
        if idx.shape != err.shape:
            raise InputError(f"plot_error_over_time: model {label!r} has {idx.shape[0]} frame indices but "
                             f"{err.shape[0]} errors")
        y = np.full(f, np.nan)
        ok = (idx >= 0) & (idx < f)
        y[idx[ok]] = err[ok]
        ax.plot(np.arange(f) * scale, y, lw=0.9, color=_COLORS[k % len(_COLORS)], label=label, zorder=2)
    ax.set_xlim(0, max(f - 1, 1) * scale)
    ax.set_ylim(bottom=0)
    ax.set_xlabel("time [s]" if fps else "frame")
    ax.set_ylabel(ylabel)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.005, 1.0), borderaxespad=0.0)
    ax.set_title(title or "error over time", fontsize=10)
    return _save(fig, path)


def plot_per_joint_error(per_joint: Mapping[str, Sequence[float]], joint_names: Sequence[str],
                         path: str | os.PathLike, title: str | None = None, ylabel: str = "MPJPE [mm]",
                         dpi: int = 110) -> Path:
    """Bars of an error per joint, one bar per model in each joint's group.

    Args:
        per_joint: model label -> per-joint mean error, in the order of ``joint_names``.
        joint_names: the joints (e.g. ``MPJPE_JOINT_NAMES``, the 20 MPJPE joints).
        path, title, ylabel, dpi: as :func:`plot_error_per_action`.
    """
    _check_models(per_joint, "plot_per_joint_error")
    for label, v in per_joint.items():
        if len(v) != len(joint_names):
            raise InputError(f"plot_per_joint_error: model {label!r} has {len(v)} values for "
                             f"{len(joint_names)} joints")
    fig = _figure(min(14.0, max(7.0, 0.42 * len(joint_names) * max(1, len(per_joint)) ** 0.5 + 2)), 4.0, dpi)
    ax = fig.subplots()
    _grouped_bars(ax, [n.replace("_", " ") for n in joint_names], per_joint, None)
    ax.set_ylabel(ylabel)
    ax.set_title(title or "error per joint", fontsize=10)
    return _save(fig, path)


def _safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "-_." else "_" for c in name)


def write_evaluation_plots(results: Mapping[str, "ModelEvaluation"], out_dir: str | os.PathLike,
                           split: str | None = None, sequence: str | None = None, dpi: int = 110) -> list[Path]:
    """Draw the three plots of evaluation results into ``out_dir``.

    Args:
        results: label -> :class:`~empose_core.evaluate.protocol.ModelEvaluation` (one protocol).
        out_dir: folder for :data:`PLOT_FILES` (created).
        split: frame split of the per-action and per-joint bars (default: the protocol's).
        sequence: id of the sequence for the over-time plot (default: the first one). The line shows
            every evaluated frame (split ``all``); the shading marks the ``miss`` frames (of any of the
            models, when they look at different sensors).

    Returns:
        the paths written.

    Raises:
        InputError: no results, or ``sequence`` not in the data.
    """
    from empose_core.evaluate.metrics import MPJPE_JOINT_NAMES

    if not results:
        raise InputError("write_evaluation_plots: no results")
    out = Path(out_dir)
    first = next(iter(results.values()))
    ids = [s.id for s in first.sequences]
    seq_id = ids[0] if sequence is None else sequence
    if seq_id not in ids:
        raise InputError(f"--plot-sequence {seq_id!r}: no such sequence (have {ids})")
    split_name = split or next(iter(results.values())).table(split).split
    proto = first.protocol
    paths = []
    per_action = {m: {a: (s.mean, s.std) for a, s in r.per_action(split).items()} for m, r in results.items()}
    paths.append(plot_error_per_action(
        per_action, out / PLOT_FILES["per_action"], dpi=dpi,
        title=f"MPJPE per action ({proto} protocol, split {split_name}; bars: mean, whiskers: + pooled std)"))
    series, missing, fps = {}, None, None
    for m, r in results.items():
        s = next(x for x in r.sequences if x.id == seq_id)
        series[m] = s.mpjpe_over_time("all")
        # models may look at different sensors (deploy: their own): shade where any of them misses one
        missing = s.missing.copy() if missing is None else missing | s.missing
        fps = s.fps
    paths.append(plot_error_over_time(
        series, missing, out / PLOT_FILES["over_time"].format(seq=_safe(seq_id)), fps=fps, dpi=dpi,
        title=f"{seq_id}: MPJPE per frame ({proto} protocol; shaded: a sensor missing)"))
    per_joint = {m: r.per_joint(split)[1] for m, r in results.items()}
    paths.append(plot_per_joint_error(
        per_joint, MPJPE_JOINT_NAMES, out / PLOT_FILES["per_joint"], dpi=dpi,
        title=f"MPJPE per joint ({proto} protocol, split {split_name})"))
    return paths
