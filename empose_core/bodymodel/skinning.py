"""Linear blend skinning (LBS) maths for SMPL-family models, batched torch, float32 or float64.

Conventions: SMPL frame (metres, y up, facing +z, +x = the subject's left); rotation matrices act
on column vectors. Joint frames are world-aligned at rest, so a joint's local rotation is expressed
in the rest-pose world axes. With rest joints ``J`` (for the current shape), local rotations
``R_j`` and parents ``p(j)``:

* global rotation  ``G_j = G_p(j) R_j`` (root: ``G_0 = R_0``);
* posed joint      ``X_j = G_p(j) (J_j - J_p(j)) + X_p(j)`` (root: ``X_0 = J_0``, so the root
  rotates about the pelvis rest joint);
* skinned vertex   ``v' = sum_j w_vj (G_j (v - J_j) + X_j)`` with ``v`` the shaped and
  pose-corrected rest vertex ``v_template + S beta + P (R - I)``.

The kinematic chain is evaluated one tree depth at a time (11 steps for SMPL-H instead of 52):
the parents of the joints at depth d are exactly the joints at depth d - 1.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
import torch


@dataclass(frozen=True)
class TreeLevels:
    """The kinematic tree grouped by depth, for :func:`forward_kinematics`.

    Attributes:
        order: ``(J,)`` joint indices sorted by depth (stable); depth d occupies
            ``order[offsets[d]:offsets[d + 1]]``.
        parent_pos: ``(J,)`` for each entry of ``order``, the position of its parent inside the
            previous depth's block (0 for the root).
        inverse: ``(J,)`` position of joint j in ``order``.
        offsets: python ints, block boundaries (len = depth count + 1).
    """

    order: torch.Tensor
    parent_pos: torch.Tensor
    inverse: torch.Tensor
    offsets: tuple[int, ...]

    def to(self, device: torch.device | str) -> "TreeLevels":
        return TreeLevels(self.order.to(device), self.parent_pos.to(device), self.inverse.to(device),
                          self.offsets)


def tree_levels(parents: Sequence[int] | np.ndarray | torch.Tensor) -> TreeLevels:
    """Group joints by depth. ``parents``: ``(J,)``, root -1, ``parents[j] < j`` for j > 0."""
    par = [int(p) for p in (parents.tolist() if hasattr(parents, "tolist") else parents)]
    depth = [0] * len(par)
    for j in range(1, len(par)):
        depth[j] = depth[par[j]] + 1
    order = sorted(range(len(par)), key=lambda j: (depth[j], j))
    pos_in_level: dict[int, int] = {}
    offsets = [0]
    for d in range(max(depth) + 1):
        block = [j for j in order if depth[j] == d]
        pos_in_level.update({j: i for i, j in enumerate(block)})
        offsets.append(offsets[-1] + len(block))
    parent_pos = [0 if par[j] < 0 else pos_in_level[par[j]] for j in order]
    inverse = [0] * len(par)
    for i, j in enumerate(order):
        inverse[j] = i
    as_long = lambda v: torch.tensor(v, dtype=torch.long)  # noqa: E731
    return TreeLevels(as_long(order), as_long(parent_pos), as_long(inverse), tuple(offsets))


def forward_kinematics(rot: torch.Tensor, rest_joints: torch.Tensor, parents: torch.Tensor,
                       levels: TreeLevels) -> tuple[torch.Tensor, torch.Tensor]:
    """Chain local joint rotations into global rotations and posed joint positions.

    Args:
        rot: ``(B, J, 3, 3)`` local rotations (world-aligned rest frames).
        rest_joints: ``(B, J, 3)`` or ``(1, J, 3)`` rest joint positions, metres.
        parents: ``(J,)`` long, root -1.
        levels: :func:`tree_levels` of ``parents`` on the same device.

    Returns:
        ``(G, X)``: global rotations ``(B, J, 3, 3)`` and posed joint positions ``(B, J, 3)``
        (root at its rest position; no global translation).
    """
    # Offsets from the parent joint (root: its own position, so the root turns about itself).
    rel = rest_joints - rest_joints[:, parents.clamp(min=0)]
    rel = torch.cat([rest_joints[:, :1], rel[:, 1:]], dim=1)
    order, ppos, off = levels.order, levels.parent_pos, levels.offsets
    root = order[:1]
    g_prev = rot[:, root]
    x_prev = rel[:, root].expand(rot.shape[0], 1, 3)
    gs, xs = [g_prev], [x_prev]
    for d in range(1, len(off) - 1):
        idx = order[off[d]:off[d + 1]]
        pp = ppos[off[d]:off[d + 1]]
        gp = g_prev[:, pp]
        g_prev = gp @ rot[:, idx]
        x_prev = (gp @ rel[:, idx].unsqueeze(-1)).squeeze(-1) + x_prev[:, pp]
        gs.append(g_prev)
        xs.append(x_prev)
    inv = levels.inverse
    return torch.cat(gs, dim=1)[:, inv], torch.cat(xs, dim=1)[:, inv]


def pose_features(rot: torch.Tensor) -> torch.Tensor:
    """Pose-corrective feature ``(R_j - I)`` of joints 1..J_in-1, flattened row-major.

    ``rot``: ``(B, J_in, 3, 3)`` local rotations -> ``(B, 9 (J_in - 1))``; multiply with the first
    ``9 (J_in - 1)`` rows of the ``(P, 3V)`` posedirs (missing joints are identity: zero feature).
    """
    eye = torch.eye(3, dtype=rot.dtype, device=rot.device)
    return (rot[:, 1:] - eye).flatten(1)


def shaped_vertices(v_template: torch.Tensor, shapedirs: torch.Tensor, betas: torch.Tensor | None) -> torch.Tensor:
    """Rest vertices of a shape: ``(N, 3)`` template + betas ``(B, K')`` @ shapedirs ``(K, 3N)``.

    Only the first K' rows of ``shapedirs`` are used (K' <= K: zero-padded betas). Returns
    ``(B, N, 3)``, or ``(1, N, 3)`` for ``betas=None`` (mean shape).
    """
    if betas is None or betas.shape[-1] == 0:
        return v_template.unsqueeze(0)
    k = betas.shape[-1]
    return v_template + (betas @ shapedirs[:k]).view(betas.shape[0], -1, 3)


def skin(v_posed: torch.Tensor, weights: torch.Tensor, g: torch.Tensor, x: torch.Tensor,
         rest_joints: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning.

    Args:
        v_posed: ``(B, N, 3)`` or ``(1, N, 3)`` shaped, pose-corrected rest vertices.
        weights: ``(N, J)`` skinning weights.
        g: ``(B, J, 3, 3)`` global joint rotations; x: ``(B, J, 3)`` posed joints.
        rest_joints: ``(B, J, 3)`` or ``(1, J, 3)`` rest joints.

    Returns:
        ``(B, N, 3)`` skinned vertices (no global translation).
    """
    b, nj = g.shape[:2]
    t = x - (g @ rest_joints.unsqueeze(-1)).squeeze(-1)  # v' = G v + t per joint
    a = torch.cat([g, t.unsqueeze(-1)], dim=-1).reshape(b, nj, 12)
    blend = torch.matmul(weights, a).view(b, -1, 3, 4)  # per-vertex blended [G | t]
    return torch.einsum("bnij,bnj->bni", blend[..., :3], v_posed.expand(b, -1, -1)) + blend[..., 3]
