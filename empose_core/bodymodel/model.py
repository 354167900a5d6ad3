"""The torch body model: SMPL-family linear blend skinning on the full mesh, joints only, or a vertex subset.

Frames and units: SMPL frame (metres, y up, facing +z, +x = the subject's left); poses are
axis-angle (radians) or rotation matrices in the world-aligned rest frames of the joints. The root
rotates about the pelvis rest joint ``J_0(betas)``: ``v = R_0 (v_rest - J_0) + J_0 + trans`` for a
vertex skinned to the root only, so ``trans`` is the model-origin translation (pelvis =
``trans + J_0(betas)`` at any root rotation).

Per call the model does no work that depends only on the file: the joint template and joint shape
directions (``J_regressor @ v_template``, ``J_regressor @ shapedirs``) are computed at
construction, vertex-subset slices are cached, and the posedirs matmul is skipped when the file's
posedirs are all zero (the embedded default) and limited to the given joints otherwise.

The body-model arrays are non-persistent buffers: a network holding a BodyModel does not save the
(licence-restricted) model inside its ``state_dict``.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np
import torch
from torch import nn

from empose_core.bodymodel.files import BodyModelData
from empose_core.bodymodel.skinning import (TreeLevels, forward_kinematics, pose_features, shaped_vertices,
                                            skin, tree_levels)
from empose_core.errors import InputError
from empose_core.rotations import axis_angle_to_matrix

_DTYPES = (torch.float32, torch.float64)


@dataclass(frozen=True)
class BodyOutput:
    """Result of a body-model evaluation (SMPL frame, metres).

    Attributes:
        vertices: ``(B, V, 3)`` skinned vertices + trans (``(B, n, 3)`` for a VertexSubset, in
            the subset's order), or None from ``forward_joints``.
        joints: ``(B, J, 3)`` posed rest joints + trans (what SMPL calls ``Jtr``; not regressed
            from the posed mesh).
        joint_rotations: ``(B, J, 3, 3)`` global (chain-accumulated) joint rotations.
    """

    vertices: torch.Tensor | None
    joints: torch.Tensor
    joint_rotations: torch.Tensor


class BodyModel(nn.Module):
    """SMPL / SMPL-H / SMPL-X skinning in torch (buffers only, no parameters).

    Args:
        data: the model arrays (:func:`~empose_core.bodymodel.load_body_model_file`).
        num_betas: shape components to use, 0..data.num_betas (EM-POSE uses 10); None = all.
        dtype: torch.float32 or torch.float64.
        device: where the buffers live.

    Raises:
        InputError: num_betas larger than the file's component count, or an unsupported dtype.

    Call as ``bm(pose, betas=None, trans=None) -> BodyOutput`` (see :meth:`forward`).
    """

    def __init__(self, data: BodyModelData, num_betas: int | None = 10, dtype: torch.dtype = torch.float32,
                 device: torch.device | str = "cpu") -> None:
        super().__init__()
        if dtype not in _DTYPES:
            raise InputError(f"dtype: {dtype} is not supported, use torch.float32 or torch.float64")
        k_file = data.num_betas
        if num_betas is None:
            num_betas = k_file
        if not isinstance(num_betas, (int, np.integer)) or isinstance(num_betas, bool) or num_betas < 0:
            raise InputError(f"num_betas: expected a non-negative int, got {num_betas!r}")
        if num_betas > k_file:
            raise InputError(f"num_betas={num_betas}: the body model '{data.name}' has only {k_file} shape "
                             "components")
        self.data = data
        self.num_betas = int(num_betas)
        self.num_vertices = data.num_vertices
        self.num_joints = data.num_joints
        self.joint_names: tuple[str, ...] = data.joint_names
        self.model_type = data.model_type
        self.has_posedirs = data.has_posedirs
        nv, nj, k = self.num_vertices, self.num_joints, self.num_betas

        shapedirs = np.ascontiguousarray(data.shapedirs[:, :, :k].reshape(nv * 3, k).T)  # (K, 3V)
        jreg = data.J_regressor
        joint_template = jreg @ data.v_template  # (J, 3)
        joint_shapedirs = np.einsum("jv,vck->kjc", jreg, data.shapedirs[:, :, :k]).reshape(k, nj * 3)
        if self.has_posedirs:
            p = data.posedirs.shape[2]
            posedirs = np.ascontiguousarray(data.posedirs.reshape(nv * 3, p).T)  # (P, 3V)
        else:
            posedirs = np.zeros((0, nv * 3))

        def buf(name: str, array: np.ndarray, floating: bool = True) -> None:
            t = torch.tensor(np.asarray(array), dtype=dtype if floating else torch.long)
            self.register_buffer(name, t.to(device), persistent=False)

        buf("v_template", data.v_template)
        buf("shapedirs", shapedirs)
        buf("posedirs", posedirs)
        buf("weights", data.weights)
        buf("J_regressor", jreg)
        buf("joint_template", joint_template)
        buf("joint_shapedirs", joint_shapedirs)
        buf("parents", data.parents, floating=False)
        buf("faces", data.faces, floating=False)
        self._levels_cpu: TreeLevels = tree_levels(data.parents)
        self._levels: TreeLevels = self._levels_cpu.to(device)
        self._subsets: dict[tuple[int, ...], VertexSubset] = {}

    # -- nn.Module plumbing -------------------------------------------------------------------------
    def _apply(self, fn: Any, *args: Any, **kwargs: Any) -> "BodyModel":
        out = super()._apply(fn, *args, **kwargs)
        self._levels = self._levels_cpu.to(self.v_template.device)
        return out

    @property
    def dtype(self) -> torch.dtype:
        return self.v_template.dtype

    @property
    def device(self) -> torch.device:
        return self.v_template.device

    def extra_repr(self) -> str:
        return (f"name={self.data.name!r}, type={self.model_type}, vertices={self.num_vertices}, "
                f"joints={self.num_joints}, num_betas={self.num_betas}, posedirs={self.has_posedirs}")

    # -- public API ---------------------------------------------------------------------------------
    def forward(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                trans: torch.Tensor | None = None) -> BodyOutput:
        """Skin the full mesh.

        Args:
            pose: ``(B, J_in, 3)`` axis-angle (rad), ``(B, 3 J_in)``, or ``(B, J_in, 3, 3)``
                rotation matrices; joints in the model's order, ``J_in <= J``, the missing joints
                are identity (e.g. J_in = 22: root + 21 body joints, flat hands).
            betas: ``(B, K)``, ``(1, K)`` or ``(K,)``, K <= num_betas (zero-padded); None = mean shape.
            trans: ``(B, 3)`` or ``(3,)`` metres, the model-origin translation; None = 0.

        Returns:
            BodyOutput with vertices ``(B, V, 3)``, joints ``(B, J, 3)``, joint_rotations
            ``(B, J, 3, 3)``.

        Raises:
            InputError: wrong shapes, too many joints or betas, NaN/inf values.
        """
        return self._evaluate(pose, betas, trans, self.v_template, self.shapedirs, self.posedirs, self.weights)

    def forward_joints(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                       trans: torch.Tensor | None = None) -> BodyOutput:
        """Like :meth:`forward` without the mesh (``vertices`` is None); much cheaper."""
        return self._evaluate(pose, betas, trans, None, None, None, None)

    def rest_joints(self, betas: torch.Tensor | None = None) -> torch.Tensor:
        """Rest joint positions of a shape: ``(B, J, 3)`` metres (``(1, J, 3)`` for None = mean shape)."""
        b = self._check_betas(betas, None)
        return self._rest_joints(b)

    def vertex_subset(self, vertex_ids: Sequence[int] | np.ndarray | torch.Tensor) -> "VertexSubset":
        """A cached evaluator of the vertices ``vertex_ids`` only (order kept, repeats allowed).

        Raises InputError for ids that are not integers in [0, V).
        """
        ids = _vertex_ids(vertex_ids, self.num_vertices)
        sub = self._subsets.get(ids)
        if sub is None:
            sub = self._subsets[ids] = VertexSubset(self, ids)
        return sub

    # -- internals ----------------------------------------------------------------------------------
    def _rest_joints(self, betas: torch.Tensor | None) -> torch.Tensor:
        return shaped_vertices(self.joint_template, self.joint_shapedirs, betas)

    def _evaluate(self, pose: torch.Tensor, betas: torch.Tensor | None, trans: torch.Tensor | None,
                  v_template: torch.Tensor | None, shapedirs: torch.Tensor | None, posedirs: torch.Tensor | None,
                  weights: torch.Tensor | None) -> BodyOutput:
        rot = self._pose_rotations(pose)
        bsz, j_in = rot.shape[:2]
        b = self._check_betas(betas, bsz)
        t = self._check_trans(trans, bsz)
        rest = self._rest_joints(b)
        nj = self.num_joints
        full = rot
        if j_in < nj:
            eye = torch.eye(3, dtype=rot.dtype, device=rot.device).expand(bsz, nj - j_in, 3, 3)
            full = torch.cat([rot, eye], dim=1)
        g, x = forward_kinematics(full, rest, self.parents, self._levels)
        verts = None
        if v_template is not None:
            v = shaped_vertices(v_template, shapedirs, b)
            if posedirs.shape[0] and j_in > 1:
                n_feat = 9 * (j_in - 1)
                v = v + (pose_features(rot) @ posedirs[:n_feat]).view(bsz, -1, 3)
            verts = skin(v, weights, g, x, rest)
            if t is not None:
                verts = verts + t.unsqueeze(1)
        if t is not None:
            x = x + t.unsqueeze(1)
        return BodyOutput(vertices=verts, joints=x, joint_rotations=g)

    def _tensor(self, value: Any, name: str) -> torch.Tensor:
        if not isinstance(value, torch.Tensor):
            try:
                value = torch.as_tensor(np.asarray(value, dtype=np.float64))
            except (TypeError, ValueError) as exc:
                raise InputError(f"{name}: not a numeric array ({exc})") from None
        if value.dtype != self.dtype or value.device != self.device:
            value = value.to(device=self.device, dtype=self.dtype)
        if not bool(torch.isfinite(value).all()):
            raise InputError(f"{name}: contains NaN or inf values")
        return value

    def _pose_rotations(self, pose: Any) -> torch.Tensor:
        p = self._tensor(pose, "pose")
        nj = self.num_joints
        if p.dim() == 2 and p.shape[1] % 3 == 0 and p.shape[1] > 0:
            rot = axis_angle_to_matrix(p.reshape(p.shape[0], -1, 3))
        elif p.dim() == 3 and p.shape[2] == 3 and p.shape[1] > 0:
            rot = axis_angle_to_matrix(p)
        elif p.dim() == 4 and p.shape[2:] == (3, 3) and p.shape[1] > 0:
            rot = p
        else:
            raise InputError(f"pose: shape {tuple(p.shape)} is not (B, J_in, 3) axis-angle, (B, 3*J_in) or "
                             f"(B, J_in, 3, 3) rotation matrices with 1 <= J_in <= {nj}")
        if rot.shape[1] > nj:
            raise InputError(f"pose: {rot.shape[1]} joints given, but the body model '{self.data.name}' has {nj}")
        return rot

    def _check_betas(self, betas: Any, bsz: int | None) -> torch.Tensor | None:
        if betas is None:
            return None
        b = self._tensor(betas, "betas")
        if b.dim() == 1:
            b = b.unsqueeze(0)
        if b.dim() != 2 or (bsz is not None and b.shape[0] not in (1, bsz)):
            want = "(K,), (1, K)" + (f" or ({bsz}, K)" if bsz is not None else " or (B, K)")
            raise InputError(f"betas: shape {tuple(b.shape)}, expected {want}")
        if b.shape[1] > self.num_betas:
            raise InputError(f"betas: {b.shape[1]} shape values given, but the body model uses num_betas="
                             f"{self.num_betas} (the file '{self.data.name}' has {self.data.num_betas})")
        return b

    def _check_trans(self, trans: Any, bsz: int) -> torch.Tensor | None:
        if trans is None:
            return None
        t = self._tensor(trans, "trans")
        if t.dim() == 1:
            t = t.unsqueeze(0)
        if t.dim() != 2 or t.shape[1] != 3 or t.shape[0] not in (1, bsz):
            raise InputError(f"trans: shape {tuple(t.shape)}, expected ({bsz}, 3) or (3,) metres")
        return t


class VertexSubset:
    """Evaluates a BodyModel at a few vertices only (e.g. tracker sites); made by ``bm.vertex_subset``.

    Holds the subset slices of v_template ``(n, 3)``, shapedirs ``(K, 3n)``, posedirs ``(P, 3n)``
    and weights ``(n, J)``; they follow the model's dtype and device (re-sliced when the model
    was moved). ``sub(pose, betas, trans)`` takes the arguments of :meth:`BodyModel.forward` and
    returns a BodyOutput with vertices ``(B, n, 3)`` in ``vertex_ids`` order.
    """

    def __init__(self, model: BodyModel, vertex_ids: tuple[int, ...]) -> None:
        self.model = model
        self.vertex_ids = vertex_ids
        self._slice()

    def _slice(self) -> None:
        m = self.model
        ids = torch.tensor(self.vertex_ids, dtype=torch.long, device=m.device)
        cols = (ids.unsqueeze(1) * 3 + torch.arange(3, device=m.device)).reshape(-1)
        self.v_template = m.v_template[ids]
        self.shapedirs = m.shapedirs[:, cols].contiguous()
        self.posedirs = m.posedirs[:, cols].contiguous()
        self.weights = m.weights[ids].contiguous()

    def __len__(self) -> int:
        return len(self.vertex_ids)

    def __call__(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                 trans: torch.Tensor | None = None) -> BodyOutput:
        m = self.model
        if self.v_template.dtype != m.dtype or self.v_template.device != m.device:
            self._slice()
        return m._evaluate(pose, betas, trans, self.v_template, self.shapedirs, self.posedirs, self.weights)


def _vertex_ids(vertex_ids: Any, nv: int) -> tuple[int, ...]:
    a = vertex_ids.detach().cpu().numpy() if isinstance(vertex_ids, torch.Tensor) else np.asarray(vertex_ids)
    if a.ndim != 1 or a.size == 0 or a.dtype.kind not in "iu":
        raise InputError(f"vertex_ids: expected a non-empty 1-D list of integer vertex ids, got {a.shape} {a.dtype}")
    a = a.astype(np.int64)
    if a.min() < 0 or a.max() >= nv:
        raise InputError(f"vertex_ids: ids must lie in [0, {nv - 1}], got [{a.min()}, {a.max()}]")
    return tuple(int(i) for i in a)
