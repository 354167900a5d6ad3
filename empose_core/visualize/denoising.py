"""The denoising comparison picture (EM-POSE supplement Fig. 12): one frame with a missing sensor,
ground truth beside the estimates of several models (e.g. LGD RNN and the two-stage denoiser).

Each panel is the body of the normalised frame of the evaluation (SMPL axes, y up; the root
orientation relative to the body-worn reference, trans = 0), posed with the model's theta and the
betas its metrics used, pelvis moved to 0.95 m above the ground so every panel stands on the same
line. Panel titles carry the frame's MPJPE (mm, the 20 MPJPE joints of the metrics). The sensors
of the recording are drawn on the ground-truth panel, aligned at the pelvis; the missing ones are
marked with a red cross at their last valid position.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Mapping

import numpy as np
import torch

from empose_core.errors import InputError

PELVIS_HEIGHT = 0.95


def _posed_joints(body_model, theta: torch.Tensor, betas: torch.Tensor) -> np.ndarray:
    with torch.no_grad():
        out = body_model.forward_joints(theta.reshape(1, 22, 3).to(body_model.dtype),
                                        betas.reshape(1, -1)[:, :body_model.num_betas].to(body_model.dtype))
    j = out.joints[0, :22].double().numpy()
    return j - j[0] + np.array([0.0, PELVIS_HEIGHT, 0.0])


def pick_frame(results: Mapping[str, Any], sequence: str | None = None, baseline: str | None = None,
               other: str | None = None, masks: Mapping[str, np.ndarray] | None = None,
               max_missing: int = 2) -> tuple[str, int]:
    """``(sequence id, frame)``: the frame with a missing sensor where ``baseline``'s per-frame
    MPJPE exceeds ``other``'s the most (default: the first two models), over ``sequence`` or all.

    ``masks`` (sequence id -> ``(F, 12)`` bool sensor validity) restricts the choice to frames with
    1 to ``max_missing`` missing sensors (the supplement's case: 1-2 of 12 missing), leaving out
    frames where a wireless drop took (almost) all sensors.

    Raises:
        InputError: fewer than two models, or no evaluated frame with a missing sensor.
    """
    labels = list(results)
    if len(labels) < 2:
        raise InputError("denoising figure: needs at least two models")
    a, b = results[baseline or labels[0]], results[other or labels[1]]
    best = (None, -1, -np.inf)
    for sa, sb in zip(a.sequences, b.sequences):
        if sequence is not None and sa.id != sequence:
            continue
        ta, ea = sa.mpjpe_over_time("all")
        tb, eb = sb.mpjpe_over_time("all")
        if len(ta) == 0:
            continue
        miss = sa.missing[ta]
        if masks is not None and sa.id in masks:
            n_missing = (~np.asarray(masks[sa.id], bool)).sum(-1)[ta]
            miss = miss & (n_missing >= 1) & (n_missing <= max_missing)
        if not miss.any():
            continue
        d = np.where(miss, ea - eb, -np.inf)
        i = int(np.argmax(d))
        if d[i] > best[2]:
            best = (sa.id, int(ta[i]), float(d[i]))
    if best[0] is None:
        raise InputError("denoising figure: no evaluated frame with a missing sensor"
                         + (f" in sequence {sequence!r}" if sequence else ""))
    return best[0], best[1]


def denoising_figure(results: Mapping[str, Any], data: str | os.PathLike, out_png: str | os.PathLike,
                     body_model=None, sequence: str | None = None, frame: int | None = None,
                     view: float = 30.0) -> dict[str, Any]:
    """Draw ground truth and each model's estimate of one frame with a missing sensor.

    Args:
        results: label -> :class:`~empose_core.evaluate.protocol.ModelEvaluation` of the same data
            and protocol (e.g. ``evaluate(data, ["lgd_rnn_12", "two_stage_12"])``).
        data: the EM-POSE-format folder that was evaluated (for the sensor readings).
        out_png: the picture to write.
        body_model: for the FK (default: the embedded default model).
        sequence, frame: the frame to draw; default :func:`pick_frame` (the missing-sensor frame
            where the first model is worst relative to the second).
        view: camera azimuth in degrees (0 = front).
    Returns:
        ``{"sequence", "frame", "missing": [sensor names], "mpjpe_mm": {label: error}, "path"}``.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from empose_core.data.empose_format import read_sequence
    from empose_core.sensors.sets import SENSOR_NAMES
    from empose_core.visualize.skeleton import draw_skeleton, project

    if body_model is None:
        from empose_core.bodymodel import default_body_model

        body_model = default_body_model(num_betas=10)
    if sequence is None or frame is None:
        masks = {}
        for s in next(iter(results.values())).sequences:
            f = sorted(Path(data).rglob(f"{s.id}_clean.npz"))
            if f:
                masks[s.id] = read_sequence(f[0]).sensor_masks.numpy().astype(bool)
        sequence, frame = pick_frame(results, sequence, masks=masks)
    labels = list(results)
    seqs = {k: next((s for s in r.sequences if s.id == sequence), None) for k, r in results.items()}
    if any(s is None for s in seqs.values()):
        raise InputError(f"denoising figure: sequence {sequence!r} is not in every result")
    first = seqs[labels[0]]
    if not 0 <= frame < first.theta.shape[0]:
        raise InputError(f"denoising figure: frame {frame} outside sequence {sequence!r} ({first.theta.shape[0]} frames)")
    files = sorted(Path(data).rglob(f"{sequence}_clean.npz"))
    if not files:
        raise InputError(f"denoising figure: no file {sequence}_clean.npz under {data}")
    raw = read_sequence(files[0])
    mask = raw.sensor_masks[frame].numpy().astype(bool)
    missing = [SENSOR_NAMES[i] for i in np.flatnonzero(~mask)]
    gt = _posed_joints(body_model, first.gt_pose[frame], first.gt_betas)
    panels = [("ground truth", gt, None)]
    errs: dict[str, float] = {}
    for k in labels:
        s = seqs[k]
        j = _posed_joints(body_model, s.theta[frame], s.betas[frame] if s.betas.dim() == 2 else s.betas)
        t, e = s.mpjpe_over_time("all")
        hit = np.flatnonzero(t == frame)
        errs[k] = float(e[hit[0]]) if hit.size else float("nan")
        panels.append((k, j, errs[k]))
    fig = Figure(figsize=(3.0 * len(panels), 4.2), dpi=110)
    FigureCanvasAgg(fig)
    for i, (title, j, err) in enumerate(panels):
        ax = fig.add_subplot(1, len(panels), i + 1)
        draw_skeleton(ax, j, view=view, half_width=0.9, height=(-0.05, 2.0))
        if i > 0:  # the ground truth faintly behind each estimate
            pg = project(gt, view)
            ax.scatter(pg[:, 0] - pg[0, 0] + project(j, view)[0, 0], pg[:, 1], s=6, c="#bbbbbb", zorder=1)
        ax.set_title(title if err is None else f"{title}\nMPJPE {err:.0f} mm", fontsize=9)
    fig.suptitle(f"{sequence}, frame {frame}: missing {', '.join(missing) if missing else 'none'}", fontsize=9)
    fig.tight_layout()
    out = Path(out_png)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out)
    return {"sequence": sequence, "frame": int(frame), "missing": missing, "mpjpe_mm": errs, "path": str(out)}
