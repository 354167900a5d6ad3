"""Virtual EM sensors: sensor poses rendered from a posed body model (reference-spec 3.2-3.4).

Only the vertices the frames need (the sites, their auxiliary vertices and the 1-ring of every
site) are skinned, through ``BodyModel.vertex_subset``; the result equals the same computation on
the full mesh. Everything is differentiable with respect to pose, betas, trans and offsets (the
LGD model takes gradients through it).

Frames: world = the body model's SMPL frame (y up, facing +z, +x = subject's left), metres.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import torch
from torch import nn

from empose_core.errors import InputError
from empose_core.sensors.frames import sensor_frames, sensor_frames_from_mesh
from empose_core.sensors.measurements import SensorMeasurements
from empose_core.sensors.offsets import SubjectOffsets, apply_offsets
from empose_core.sensors.sets import SensorSetSpec, get_sensor_set
from empose_core.sensors.sites import SiteTable, site_table

if TYPE_CHECKING:
    from empose_core.bodymodel import BodyModel



class SensorPoses(NamedTuple):
    """Sensor poses of one frame batch: positions ``(B, S, 3)`` metres, rotations ``(B, S, 3, 3)``
    (columns x = tangent, y = bitangent, z = normal, world coordinates)."""

    positions: torch.Tensor
    rotations: torch.Tensor


def _offset_tensors(offsets, names: tuple[str, ...], dtype, device):
    if offsets is None:
        return None
    if isinstance(offsets, SubjectOffsets):
        o = offsets if offsets.names == names else offsets.select(names)
        return o.means.to(dtype=dtype, device=device), o.r.to(dtype=dtype, device=device)
    try:
        t, r = offsets
    except (TypeError, ValueError):
        raise InputError("offsets must be a SubjectOffsets or a (t, r) pair of tensors") from None
    s = len(names)
    if t.shape[-2:] != (s, 3) or r.shape[-3:] != (s, 3, 3):
        raise InputError(f"offsets (t, r) must have shapes (..., {s}, 3) and (..., {s}, 3, 3), got "
                         f"{tuple(t.shape)} and {tuple(r.shape)}")
    return t.to(dtype=dtype, device=device), r.to(dtype=dtype, device=device)


class VirtualSensors(nn.Module):
    """Virtual sensors of a :class:`~empose_core.bodymodel.BodyModel` for one sensor set.

    Args:
        body_model: the body model (kept out of this module's ``state_dict`` on purpose: checkpoints
            must not embed body-model data); the module works on its device and dtype.
        sensor_set: which sensors ('12', '6', names; see :func:`get_sensor_set`).
        sites: a :class:`SiteTable` for this set (default: :func:`site_table` of the model).
        site_method: passed to :func:`site_table` when ``sites`` is None.
    """

    def __init__(self, body_model: "BodyModel", sensor_set: SensorSetSpec = "12",
                 sites: SiteTable | None = None, site_method: str = "auto"):
        super().__init__()
        ss = get_sensor_set(sensor_set)
        if sites is None:
            sites = site_table(body_model.data, ss, method=site_method)
        else:
            sites = sites.select(ss) if sites.names != ss.names else sites
        if sites.num_vertices != body_model.num_vertices:
            raise InputError(f"site table is for a model with {sites.num_vertices} vertices, the body "
                             f"model has {body_model.num_vertices}")
        self.sensor_set = ss
        self.sites = sites
        self.names = ss.names
        ids = sites.subset_vertex_ids()
        pos = {v: i for i, v in enumerate(ids)}
        faces, mask = sites.padded_faces()
        self.register_buffer("site_local", torch.tensor([pos[v] for v in sites.vertex_ids]), persistent=False)
        self.register_buffer("aux_local", torch.tensor([pos[v] for v in sites.aux_ids]), persistent=False)
        self.register_buffer("ring_local", torch.tensor([[[pos[int(c)] for c in f] for f in fs] for fs in faces],
                                                        dtype=torch.long), persistent=False)
        self.register_buffer("ring_mask", torch.as_tensor(mask), persistent=False)
        self.subset_vertex_ids = ids
        # plain attributes (not submodules): no body-model buffers in state_dict
        object.__setattr__(self, "_body_model", body_model)
        object.__setattr__(self, "_subset", body_model.vertex_subset(list(ids)))

    @property
    def body_model(self) -> "BodyModel":
        return self._body_model

    @property
    def num_sensors(self) -> int:
        return len(self.names)

    def frames_from_subset(self, vertices: torch.Tensor) -> SensorPoses:
        """Site frames from skinned subset vertices ``(..., N_sub, 3)`` (order of ``subset_vertex_ids``)."""
        p, r = sensor_frames(vertices, self.site_local, self.aux_local, self.ring_local, self.ring_mask)
        return SensorPoses(p, r)

    def forward(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                trans: torch.Tensor | None = None, offsets=None) -> SensorPoses:
        """Sensor poses for a batch of body states.

        Args:
            pose: ``(B, J_in, 3)`` axis-angle, ``(B, J_in * 3)`` or ``(B, J_in, 3, 3)`` (as BodyModel).
            betas: ``(B, K)``, ``(K,)`` or None (mean shape).
            trans: ``(B, 3)`` metres or None.
            offsets: None (sensors on the skin: the site frames), a :class:`SubjectOffsets` (its mean
                ``t`` and ``r``; rows picked by sensor name) or a ``(t, r)`` pair with shapes
                broadcastable to ``(B, S, 3)`` and ``(B, S, 3, 3)``: ``p = p~ + R~ t``, ``R = R~ r``.
        Returns:
            :class:`SensorPoses` with positions ``(B, S, 3)`` and rotations ``(B, S, 3, 3)``.
        """
        return self.forward_with_body(pose, betas, trans, offsets)[0]

    def forward_with_body(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                          trans: torch.Tensor | None = None, offsets=None):
        """As :meth:`forward`, also returning the subset's ``BodyOutput`` (joints ``(B, J, 3)``,
        joint rotations) from the same skinning pass, so callers need no second FK."""
        out = self._subset(pose, betas, trans)
        p, r = self.frames_from_subset(out.vertices)
        off = _offset_tensors(offsets, self.names, p.dtype, p.device)
        if off is not None:
            p, r = apply_offsets(p, r, *off)
        return SensorPoses(p, r), out

    def measurements(self, pose: torch.Tensor, betas: torch.Tensor | None = None,
                     trans: torch.Tensor | None = None, offsets=None) -> SensorMeasurements:
        """Sensor streams for sequences, as a :class:`SensorMeasurements` (mask all True).

        Args:
            pose: ``(B, T, J_in, 3)``, ``(B, T, J_in * 3)`` or ``(B, T, J_in, 3, 3)``.
            betas: ``(B, K)`` (constant over time), ``(B, T, K)``, ``(K,)`` or None.
            trans: ``(B, T, 3)`` or None.
            offsets: as in :meth:`forward`; a ``(t, r)`` pair may also be ``(B, T, S, 3)`` /
                ``(B, T, S, 3, 3)`` (e.g. per-frame offset draws) or ``(B, S, 3)`` / ``(B, S, 3, 3)``.
        Returns:
            positions ``(B, T, S, 3)``, rotations ``(B, T, S, 3, 3)``, mask ``(B, T, S)``.
        """
        if pose.dim() < 3:
            raise InputError(f"pose must have shape (B, T, ...) for measurements(), got {tuple(pose.shape)}")
        b, t = pose.shape[:2]
        flat_pose = pose.reshape((b * t,) + pose.shape[2:])
        flat_betas = None
        if betas is not None:
            if betas.dim() == 1:
                flat_betas = betas
            elif betas.dim() == 2:
                if betas.shape[0] != b:
                    raise InputError(f"betas has shape {tuple(betas.shape)}, expected ({b}, K)")
                flat_betas = betas[:, None, :].expand(b, t, betas.shape[-1]).reshape(b * t, -1)
            elif betas.dim() == 3 and betas.shape[:2] == (b, t):
                flat_betas = betas.reshape(b * t, -1)
            else:
                raise InputError(f"betas has shape {tuple(betas.shape)}, expected (K,), ({b}, K) or ({b}, {t}, K)")
        flat_trans = None
        if trans is not None:
            if trans.shape != (b, t, 3):
                raise InputError(f"trans has shape {tuple(trans.shape)}, expected ({b}, {t}, 3)")
            flat_trans = trans.reshape(b * t, 3)
        out = self._subset(flat_pose, flat_betas, flat_trans)
        p, r = self.frames_from_subset(out.vertices)
        s = self.num_sensors
        p, r = p.reshape(b, t, s, 3), r.reshape(b, t, s, 3, 3)
        off = _offset_tensors(offsets, self.names, p.dtype, p.device)
        if off is not None:
            ot, orr = off
            if ot.dim() == 3:  # (B, S, 3): constant over time
                ot = ot[:, None]
            if orr.dim() == 4:
                orr = orr[:, None]
            p, r = apply_offsets(p, r, ot, orr)
        mask = torch.ones((b, t, s), dtype=torch.bool, device=p.device)
        return SensorMeasurements(p, r, mask, self.names)


def virtual_sensors_from_mesh(vertices: torch.Tensor, faces: torch.Tensor, sites: SiteTable,
                              offsets=None) -> SensorPoses:
    """Reference full-mesh computation: sensor poses from posed vertices ``(..., V, 3)`` and the model's
    faces ``(F, 3)``; ``offsets`` as in :meth:`VirtualSensors.forward`."""
    p, r = sensor_frames_from_mesh(vertices, faces, sites.vertex_ids, sites.aux_ids)
    off = _offset_tensors(offsets, sites.names, p.dtype, p.device)
    if off is not None:
        p, r = apply_offsets(p, r, *off)
    return SensorPoses(p, r)
