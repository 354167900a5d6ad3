"""Sensor frames at mesh vertices (reference-spec 3.2).

For a site vertex ``v`` with auxiliary vertex ``h = h(v)`` on a (posed) mesh ``V``:

* position ``p = V[v]``;
* normal ``z = normalise(sum over faces (a, b, c) containing v of (V[b] - V[a]) x (V[c] - V[a]))``
  (stored corner order, so the sum is area weighted);
* ``u = normalise(V[h] - V[v])``, ``y = normalise(z x u)``, ``x = y x z``;
* ``R = [x | y | z]`` (columns: tangent, bitangent, normal), right-handed.

Frames are in the frame of the vertices (the SMPL world frame: y up). Degenerate input (zero-area
ring, ``u`` parallel to ``z``) gives a finite frame: zero vectors are not normalised to NaN, and when
``z x u`` vanishes the bitangent falls back to ``z x e`` with ``e`` the coordinate axis least aligned
with ``z``.
"""
from __future__ import annotations

import torch

from empose_core.errors import InputError

_EPS = 1e-12


def safe_normalize(v: torch.Tensor, eps: float = _EPS) -> torch.Tensor:
    """``v / |v|`` over the last axis; vectors shorter than ``eps`` are divided by ``eps`` (finite grads)."""
    n2 = (v * v).sum(-1, keepdim=True)
    return v / n2.clamp_min(eps * eps).sqrt()


def ring_normals(vertices: torch.Tensor, ring_faces: torch.Tensor,
                 face_mask: torch.Tensor | None = None) -> torch.Tensor:
    """Unit area-weighted normals from per-site face lists.

    Args:
        vertices: ``(..., N, 3)``.
        ring_faces: ``(S, K, 3)`` long, indices into the N vertices, stored corner order.
        face_mask: ``(S, K)`` bool; False rows (padding) are ignored. None = all faces count.
    Returns:
        ``(..., S, 3)`` unit normals.
    """
    s, k, _ = ring_faces.shape
    flat = ring_faces.reshape(-1).to(vertices.device)
    corners = vertices.index_select(-2, flat).reshape(vertices.shape[:-2] + (s, k, 3, 3))
    a, b, c = corners.unbind(-2)
    fn = torch.linalg.cross(b - a, c - a, dim=-1)  # (..., S, K, 3), |fn| = 2 * area
    if face_mask is not None:
        fn = fn * face_mask.to(device=vertices.device, dtype=vertices.dtype)[..., None]
    return safe_normalize(fn.sum(-2))


def frame_from_normal_tangent(normal: torch.Tensor, tangent: torch.Tensor) -> torch.Tensor:
    """Right-handed frame ``[x | y | z]`` with ``z = normalise(normal)``, ``y = normalise(z x tangent)``,
    ``x = y x z``.

    Args:
        normal: ``(..., 3)``; tangent: ``(..., 3)`` (need not be unit or perpendicular to the normal).
    Returns:
        ``(..., 3, 3)`` rotation matrices, columns x, y, z.
    """
    z = safe_normalize(normal)
    u = safe_normalize(tangent)
    y_raw = torch.linalg.cross(z, u, dim=-1)
    # fallback for u parallel to z: the axis least aligned with z
    e_idx = z.abs().argmin(-1)
    e = torch.nn.functional.one_hot(e_idx, 3).to(z.dtype)
    y_alt = torch.linalg.cross(z, e, dim=-1)
    bad = (y_raw * y_raw).sum(-1, keepdim=True) < 1e-16
    y = safe_normalize(torch.where(bad, y_alt, y_raw))
    x = torch.linalg.cross(y, z, dim=-1)
    return torch.stack([x, y, z], dim=-1)


def sensor_frames(vertices: torch.Tensor, site_idx: torch.Tensor, aux_idx: torch.Tensor,
                  ring_faces: torch.Tensor, face_mask: torch.Tensor | None = None
                  ) -> tuple[torch.Tensor, torch.Tensor]:
    """Sensor positions and frames at sites of a mesh (or of a vertex subset).

    Args:
        vertices: ``(..., N, 3)`` metres (a full mesh or the skinned vertex subset).
        site_idx: ``(S,)`` long, index of each site in the N vertices.
        aux_idx: ``(S,)`` long, index of each site's auxiliary vertex h(v) in the N vertices.
        ring_faces: ``(S, K, 3)`` long, faces containing each site (indices into the N vertices).
        face_mask: ``(S, K)`` bool padding mask, or None.
    Returns:
        positions ``(..., S, 3)`` metres, rotations ``(..., S, 3, 3)`` (columns x, y, z = normal).
    """
    if vertices.shape[-1:] != (3,) or vertices.dim() < 2:
        raise InputError(f"vertices must have shape (..., N, 3), got {tuple(vertices.shape)}")
    dev = vertices.device
    site_idx, aux_idx = site_idx.to(dev), aux_idx.to(dev)
    p = vertices.index_select(-2, site_idx)
    ph = vertices.index_select(-2, aux_idx)
    n = ring_normals(vertices, ring_faces, face_mask)
    return p, frame_from_normal_tangent(n, ph - p)


def sensor_frames_from_mesh(vertices: torch.Tensor, faces: torch.Tensor, vertex_ids, aux_ids
                            ) -> tuple[torch.Tensor, torch.Tensor]:
    """Reference computation on a full mesh: positions ``(..., S, 3)`` and frames ``(..., S, 3, 3)``.

    Args:
        vertices: ``(..., V, 3)``; faces: ``(F, 3)`` long; vertex_ids, aux_ids: S site / aux ids.
    The normal sums over every face of ``faces`` that contains the site (found here, not cached).
    """
    faces = torch.as_tensor(faces, dtype=torch.long)
    vids = torch.as_tensor(list(vertex_ids), dtype=torch.long)
    aids = torch.as_tensor(list(aux_ids), dtype=torch.long)
    contains = (faces[None, :, :] == vids[:, None, None]).any(-1)  # (S, F)
    k = int(contains.sum(-1).max())
    order = torch.argsort(contains.to(torch.int8), dim=-1, descending=True, stable=True)[:, :k]
    ring = faces[order]  # (S, K, 3)
    mask = torch.gather(contains, 1, order)
    return sensor_frames(vertices, vids, aids, ring, mask)
