"""Feet and the ground plane: foot / sole vertex sets and the root-height correction.

The ground is the plane y = 0 of the SMPL frame (y up). A foot's vertices are those whose largest
skinning weight belongs to its ankle or foot (toe) joint (SMPL joints 7/10 left, 8/11 right), so
the sets exist on any SMPL-family mesh (SMPL, SMPL-H, the Anny-derived default).
"""
from __future__ import annotations

import numpy as np
import torch

from empose_core.errors import InputError

#: (ankle, foot) SMPL joint indices per side (left, right).
FOOT_JOINTS: tuple[tuple[int, int], tuple[int, int]] = ((7, 10), (8, 11))


def foot_vertex_ids(weights: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """All vertices of each foot: ``(left_ids, right_ids)`` int64, from skinning weights ``(V, J)``."""
    w = np.asarray(weights)
    if w.ndim != 2 or w.shape[1] < 12:
        raise InputError(f"weights: expected (V, J >= 12) skinning weights, got shape {w.shape}")
    best = w.argmax(axis=1)
    out = []
    for ankle, foot in FOOT_JOINTS:
        ids = np.flatnonzero((best == ankle) | (best == foot)).astype(np.int64)
        if ids.size == 0:
            raise InputError(f"weights: no vertex is skinned mainly to joints {ankle}/{foot} (a foot)")
        out.append(ids)
    return out[0], out[1]


def sole_vertex_ids(v_template: np.ndarray, weights: np.ndarray, height: float = 0.05,
                    voxel: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """The low part of each foot (rest height within ``height`` m of the foot's lowest vertex),
    thinned to one vertex per ``voxel``-metre cell (the lowest in its cell): ``(left_ids, right_ids)``.

    These are the candidates for the lowest point of a foot in every pose the generator makes
    (flat, on the toes, on the heel, inverted up to 30 deg); a few hundred vertices per foot.
    """
    v = np.asarray(v_template, dtype=np.float64)
    out = []
    for ids in foot_vertex_ids(weights):
        p = v[ids]
        low = ids[p[:, 1] <= p[:, 1].min() + height]
        q = v[low]
        cell = np.floor(q / voxel).astype(np.int64)
        order = np.lexsort((q[:, 1], cell[:, 2], cell[:, 1], cell[:, 0]))
        c = cell[order]
        first = np.ones(len(order), dtype=bool)
        first[1:] = np.any(c[1:] != c[:-1], axis=1)
        out.append(np.sort(low[order[first]]))
    return out[0], out[1]


def lowest_points(model, poses: torch.Tensor, betas: torch.Tensor | None, trans: torch.Tensor | None,
                  vertex_ids: np.ndarray, chunk: int = 2048) -> torch.Tensor:
    """Lowest height (y, metres) over ``vertex_ids`` per frame: ``(T,)`` in the model's dtype.

    ``poses``: ``(T, J_in, 3)`` axis-angle; ``betas``: ``(K,)`` or None; ``trans``: ``(T, 3)`` or None.
    Evaluated in chunks of ``chunk`` frames on the model's vertex subset (no full mesh).
    """
    sub = model.vertex_subset(np.asarray(vertex_ids, dtype=np.int64))
    mins = []
    with torch.no_grad():
        for s in range(0, poses.shape[0], chunk):
            t = None if trans is None else trans[s:s + chunk]
            v = sub(poses[s:s + chunk], betas, t).vertices
            mins.append(v[..., 1].amin(dim=-1))
    return torch.cat(mins)


def ground_correction(min_y: np.ndarray, touch: np.ndarray) -> np.ndarray:
    """Vertical root offsets ``(T,)`` (metres) that put the feet on the ground plane y = 0.

    ``min_y``: ``(T,)`` lowest foot point per frame; ``touch``: ``(T,)`` bool, frames where a foot is
    on the ground (stance, standing, sitting). Touch frames get ``-min_y`` (lowest point exactly at
    y = 0); frames in the air (jumps) get the correction interpolated linearly between the nearest
    touch frames, raised where needed so that no foot goes below the ground.
    """
    min_y = np.asarray(min_y, dtype=np.float64)
    touch = np.asarray(touch, dtype=bool)
    t = np.arange(len(min_y), dtype=np.float64)
    if touch.any():
        dy = np.interp(t, t[touch], -min_y[touch])
    else:
        dy = np.zeros_like(min_y)
    return np.maximum(dy, -min_y)
