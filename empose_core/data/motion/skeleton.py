"""Body measurements for motion planning and an analytic leg IK (torch, float64).

:class:`BodyGeometry` holds what the action planners need to know about one subject (a body model
and its betas): rest joints, leg segment lengths, the standing pelvis height, foot reference points
and sole pivots. Frames: SMPL (y up, facing +z, +x = the subject's left), metres, ground y = 0.

Foot pose convention used by the planners and :func:`solve_leg_ik`: a foot's global rotation is
``R_y(yaw) @ R_x(pitch)`` (yaw about +y, 0 = toes along +z; pitch positive = toes down), and its
position is given by its *reference point* F: the point of the sole directly below the ankle joint
at rest (rest: ``(ankle_x, sole_y, ankle_z)``). Pivots (heel, toe joint) are rigid points of the
foot segment whose rest positions are :attr:`BodyGeometry.heel_rest` / ``toe_rest``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from empose_core.data.motion.ground import foot_vertex_ids, sole_vertex_ids
from empose_core.rotations import rotation_about_axis

# SMPL joint indices per side (left, right).
HIP = (1, 2)
KNEE = (4, 5)
ANKLE = (7, 8)
TOE = (10, 11)


@dataclass
class BodyGeometry:
    """Rest measurements of one subject (metres, SMPL frame, model origin at 0, T-pose).

    Attributes:
        joints: ``(J, 3)`` rest joints for the subject's betas (float64).
        sole_ids: per foot (left, right) the thinned low foot vertex ids (ground contact candidates).
        foot_ids: per foot all foot vertex ids.
        sole_y: ``(2,)`` rest height of each foot's lowest vertex (the sole), model frame.
        ground_y: the lower of the two (what touches y = 0 when standing in the T-pose).
        foot_ref_rest: ``(2, 3)`` F at rest: ``(ankle_x, sole_y, ankle_z)``.
        heel_rest: ``(2, 3)`` heel pivot at rest: the back of the sole below the ankle.
        toe_rest: ``(2, 3)`` the toe (foot) joint at rest; the push-off pivot.
        toe_tip_z: ``(2,)`` front-most z of each foot at rest.
        thigh, shin: ``(2,)`` hip-knee and knee-ankle lengths.
        pelvis_height: pelvis joint height above the ground when standing in the T-pose.
        model: the body model (for lazily computed values such as :attr:`seat_offset`).
        betas: ``(K,)`` float tensor in the model's dtype.
    """

    joints: np.ndarray
    sole_ids: tuple[np.ndarray, np.ndarray]
    foot_ids: tuple[np.ndarray, np.ndarray]
    sole_y: np.ndarray
    ground_y: float
    foot_ref_rest: np.ndarray
    heel_rest: np.ndarray
    toe_rest: np.ndarray
    toe_tip_z: np.ndarray
    thigh: np.ndarray
    shin: np.ndarray
    pelvis_height: float
    model: object = None
    betas: torch.Tensor | None = None
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def leg_length(self) -> float:
        """Mean hip-to-ankle length (m) with straight knees."""
        return float(np.mean(self.thigh + self.shin))

    @property
    def ankle_height(self) -> np.ndarray:
        """``(2,)`` ankle joint height above the sole (m)."""
        return self.joints[list(ANKLE), 1] - self.sole_y

    @property
    def toe_height(self) -> np.ndarray:
        """``(2,)`` toe joint height above the sole (m)."""
        return self.joints[list(TOE), 1] - self.sole_y

    @property
    def hip_offset(self) -> np.ndarray:
        """``(2, 3)`` hip joints relative to the pelvis joint at rest."""
        return self.joints[list(HIP)] - self.joints[0]

    def standing_pelvis(self) -> np.ndarray:
        """World pelvis position ``(3,)`` of the T-pose standing on y = 0 with the model origin above 0."""
        p = self.joints[0].copy()
        p[1] = self.pelvis_height
        return p

    def standing_feet(self) -> np.ndarray:
        """World foot reference points ``(2, 3)`` of the T-pose standing on y = 0 (sole at 0)."""
        f = self.foot_ref_rest.copy()
        f[:, 1] = self.sole_y - self.ground_y
        return f

    def foot_point_from_pivot(self, side: int, pivot_world: np.ndarray, pivot_rest: np.ndarray,
                              yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
        """World F ``(T, 3)`` of a foot rotated by ``R_y(yaw) R_x(pitch)`` about a pivot fixed in the world.

        ``pivot_world``: ``(T, 3)``; ``pivot_rest``: ``(3,)`` the pivot's rest position (a rigid point
        of the foot segment, e.g. ``heel_rest[side]`` or ``toe_rest[side]``); ``yaw``, ``pitch``: ``(T,)``.
        """
        r = foot_rotation_np(yaw, pitch)
        return pivot_world + r @ (self.foot_ref_rest[side] - pivot_rest)

    def seat_offset(self) -> float:
        """Height (m) of the pelvis joint above a seat surface when sitting (hips and knees at 90 deg).

        Computed once per subject with the body model: the lowest thigh/buttock vertex (largest weight
        on the pelvis or a hip) in that seated pose.
        """
        if "seat" not in self._cache:
            self._cache["seat"] = _seat_offset(self)
        return self._cache["seat"]


def foot_rotation_np(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """``R_y(yaw) @ R_x(pitch)`` as numpy ``(..., 3, 3)``."""
    yaw, pitch = np.asarray(yaw, dtype=np.float64), np.asarray(pitch, dtype=np.float64)
    cy, sy, cp, sp = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    z, o = np.zeros_like(cy * cp), np.ones_like(cy * cp)
    ry = np.stack([cy, z, sy, z, o, z, -sy, z, cy], -1).reshape(yaw.shape + (3, 3))
    rx = np.stack([o, z, z, z, cp, -sp, z, sp, cp], -1).reshape(pitch.shape + (3, 3))
    return ry @ rx


def _rx_np(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def max_pelvis_height(geom: BodyGeometry, state, knee_min: float = 0.0) -> float:
    """Highest pelvis (m) at the state's pelvis x/z and root rotation such that both feet are
    reachable with knees bent at least ``knee_min`` rad (0: straight legs = the standing height).

    ``state``: anything with ``pelvis`` (3,), ``root`` (yaw, pitch, roll), ``foot_pos`` (2, 3),
    ``foot_yaw`` (2,), ``foot_pitch`` (2,) (a plan ``State``).
    """
    yaw, pitch, roll = (float(v) for v in state.root)
    cy, sy = math.cos(yaw), math.sin(yaw)
    ry = np.array([[cy, 0.0, sy], [0.0, 1.0, 0.0], [-sy, 0.0, cy]])
    rz = np.array([[math.cos(roll), -math.sin(roll), 0.0], [math.sin(roll), math.cos(roll), 0.0], [0.0, 0.0, 1.0]])
    rot = ry @ _rx_np(pitch) @ rz
    j = geom.joints
    best = math.inf
    for side in range(2):
        reach = float(np.linalg.norm(j[KNEE[side]] - j[HIP[side]] + _rx_np(knee_min) @ (j[ANKLE[side]] - j[KNEE[side]])))
        off = rot @ (j[HIP[side]] - j[0])
        fr = foot_rotation_np(state.foot_yaw[side], state.foot_pitch[side])
        ankle = state.foot_pos[side] + fr @ (j[ANKLE[side]] - geom.foot_ref_rest[side])
        dxz = math.hypot(state.pelvis[0] + off[0] - ankle[0], state.pelvis[2] + off[2] - ankle[2])
        best = min(best, ankle[1] + math.sqrt(max(reach * reach - dxz * dxz, 0.0)) - off[1])
    return best


def body_geometry(model, betas: torch.Tensor | None) -> BodyGeometry:
    """Measure a subject: ``model`` is an ``empose_core.bodymodel.BodyModel``, ``betas`` ``(K,)`` or None."""
    data = model.data
    b = None if betas is None else torch.as_tensor(betas, dtype=model.dtype, device=model.device).reshape(1, -1)
    with torch.no_grad():
        joints = model.rest_joints(b)[0].double().cpu().numpy()
        feet = foot_vertex_ids(data.weights)
        soles = sole_vertex_ids(data.v_template, data.weights)
        n_j = min(model.num_joints, 22)
        zero = torch.zeros(1, n_j, 3, dtype=model.dtype, device=model.device)
        rest_feet = [model.vertex_subset(ids)(zero, b).vertices[0].double().cpu().numpy() for ids in feet]
    sole_y = np.array([v[:, 1].min() for v in rest_feet])
    ref = np.stack([joints[ANKLE[s]] for s in range(2)])
    ref[:, 1] = sole_y
    heel = ref.copy()
    toe_tip_z = np.zeros(2)
    for s, v in enumerate(rest_feet):
        low = v[v[:, 1] <= sole_y[s] + 0.01]
        near = low[np.abs(low[:, 0] - ref[s, 0]) < 0.03]
        heel[s, 2] = (near if len(near) else low)[:, 2].min()
        toe_tip_z[s] = v[:, 2].max()
    thigh = np.array([np.linalg.norm(joints[KNEE[s]] - joints[HIP[s]]) for s in range(2)])
    shin = np.array([np.linalg.norm(joints[ANKLE[s]] - joints[KNEE[s]]) for s in range(2)])
    ground_y = float(sole_y.min())
    return BodyGeometry(joints=joints, sole_ids=soles, foot_ids=feet, sole_y=sole_y, ground_y=ground_y,
                        foot_ref_rest=ref, heel_rest=heel, toe_rest=joints[list(TOE)].copy(), toe_tip_z=toe_tip_z,
                        thigh=thigh, shin=shin, pelvis_height=float(joints[0, 1] - ground_y), model=model,
                        betas=None if b is None else b[0])


def _seat_offset(geom: BodyGeometry) -> float:
    model = geom.model
    w = np.asarray(model.data.weights)
    best = w.argmax(axis=1)
    v = np.asarray(model.data.v_template)
    ids = np.flatnonzero(np.isin(best, (0, 1, 2)) & (v[:, 1] < geom.joints[1, 1] + 0.02))
    pose = torch.zeros(1, 22, 3, dtype=model.dtype, device=model.device)
    pose[0, 1, 0] = pose[0, 2, 0] = -np.pi / 2  # hips flexed 90 deg (flexion = -x)
    pose[0, 4, 0] = pose[0, 5, 0] = np.pi / 2  # knees flexed 90 deg
    with torch.no_grad():
        out = model.vertex_subset(ids)(pose, None if geom.betas is None else geom.betas[None])
    lowest = float(out.vertices[0, :, 1].min())
    return float(geom.joints[0, 1] - lowest)


def solve_leg_ik(geom: BodyGeometry, side: int, root_rot: torch.Tensor, pelvis: torch.Tensor,
                 foot_ref: torch.Tensor, foot_rot: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Analytic IK of one leg (hip 3-DoF, knee hinge, ankle 3-DoF) to place the foot exactly.

    Args:
        geom: the subject; ``side``: 0 = left, 1 = right.
        root_rot: ``(T, 3, 3)`` global pelvis rotation; ``pelvis``: ``(T, 3)`` world pelvis joint (m).
        foot_ref: ``(T, 3)`` world target of the foot reference point F (see module doc).
        foot_rot: ``(T, 3, 3)`` global target rotation of the foot (ankle) segment.

    Returns:
        ``(hip_local (T, 3, 3), knee_flexion (T,) rad, ankle_local (T, 3, 3))``. The knee bends
        about the thigh's x axis (flexion = +x) and the knee's hinge axis is turned towards the foot's
        x axis (the knee points where the foot points). Unreachable targets (too far) give a straight
        knee with the leg pointing at the target; the caller's ground correction then applies.
    """
    dt = torch.float64
    j = torch.as_tensor(geom.joints, dtype=dt)
    hip_i, knee_i, ankle_i = HIP[side], KNEE[side], ANKLE[side]
    a = j[knee_i] - j[hip_i]
    b = j[ankle_i] - j[knee_i]
    ankle_ref = j[ankle_i] - torch.as_tensor(geom.foot_ref_rest[side], dtype=dt)
    hip_w = pelvis + (root_rot @ (j[hip_i] - j[0]))
    ankle_w = foot_ref + foot_rot @ ankle_ref
    w = ankle_w - hip_w
    d2 = (w * w).sum(-1)
    p = a[1] * b[1] + a[2] * b[2]
    q = a[2] * b[1] - a[1] * b[2]
    k = 0.5 * (d2 - (a * a).sum() - (b * b).sum() - 2.0 * a[0] * b[0])
    m = torch.sqrt(p * p + q * q)
    phi = torch.atan2(q, p)
    knee = (phi + torch.acos((k / m).clamp(-1.0, 1.0))).clamp_min(0.0)
    rk = rotation_about_axis("x", knee)
    v = a + (rk @ b)  # (T, 3) hip-to-ankle in the hip's rest frame
    ex = torch.tensor([1.0, 0.0, 0.0], dtype=dt)
    f_local = _frame(v, ex.expand_as(v))
    f_world = _frame(w, foot_rot[..., :, 0])
    g_hip = f_world @ f_local.transpose(-1, -2)
    hip_local = root_rot.transpose(-1, -2) @ g_hip
    g_knee = g_hip @ rk
    ankle_local = g_knee.transpose(-1, -2) @ foot_rot
    return hip_local, knee, ankle_local


def _frame(main: torch.Tensor, hint: torch.Tensor) -> torch.Tensor:
    """Orthonormal frame ``(T, 3, 3)`` with columns (main, hint made perpendicular, main x hint)."""
    u = main / main.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    h = hint - (hint * u).sum(-1, keepdim=True) * u
    h = h / h.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    return torch.stack([u, h, torch.cross(u, h, dim=-1)], dim=-1)
