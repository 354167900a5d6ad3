"""The lean inference path of an LGD estimator: precomputed tensors, fused layers, an explicit gradient.

:class:`LeanModel` evaluates exactly the network of an :class:`~empose_core.models.estimator.Estimator`
in evaluation mode (dropout off, BatchNorm with its running statistics) on ``B`` independent rows,
with the work that depends only on the weights and the body model done once at construction:

* **renderer**: the body model is reduced to the 22 body joints and the vertices the active sensors'
  frames need (sites, auxiliary vertices, 1-rings: ~90 of them). Hand joints are identity in every
  estimate, so their skinning weights are folded into their nearest body ancestor (exact: a vertex
  skinned to a joint with identity rotation below the wrist moves rigidly with the wrist). Padding
  faces of the rings are degenerate (site, site, site) so they add a zero normal and no mask is needed.
  The degenerate-frame fallback of :func:`~empose_core.sensors.frames.frame_from_normal_tangent`
  (tangent parallel to the normal) is left out: it never triggers on a body mesh.
* **gradient**: ``dL_r/dtheta`` and ``dL_r/dbeta`` of the reconstruction loss
  (:func:`~empose_core.models.lgd.reconstruction_loss`) are computed in closed form instead of by
  autograd (about 10x faster at batch 1, no graph): reverse-mode by hand through the loss, the offsets,
  the sensor frames (normalisations and cross products) and the skinning; through the kinematic
  chain with *torques*: a world rotation ``omega`` at joint j turns its whole subtree about ``X_j``, so
  ``dL/domega_j = sum_{k in sub(j)} (tau_k + X_k x gX_k) - X_j x sum_{k in sub(j)} gX_k`` with
  ``tau_k = vee(gG_k G_k^T - G_k gG_k^T)``; subtree sums are one (22, 22) matmul. The local rotation
  gradient ``G_j^T dL/domega_j`` maps to axis-angle with the transposed right Jacobian of SO(3),
  ``J_r(theta)^T g = g + a theta x g + b theta x (theta x g)``, ``a = (1 - cos phi) / phi^2``,
  ``b = (phi - sin phi) / phi^3``. Tested against autograd of the library renderer.
* **networks**: BatchNorm folded into the preceding Linear, the two LGD iteration MLPs (pose and
  shape, same input) evaluated together (first layer one matmul, hidden layers one batched matmul,
  output layers apart), the first layer's product with the features ``x`` (the same in all N
  iterations) computed once per frame, the two init heads fused, the LSTM stepped by hand for one
  frame (``[x, h] [W_ih; W_hh]`` one matmul per layer; gate order permuted to i, f, o, g so one
  sigmoid covers three gates) and by ``nn.LSTM`` for a whole chunk.
* **few operations at batch 1**: one frame is ~1,800 tensor operations whose dispatch costs more
  than their arithmetic, so tiny products are broadcast products and sums (:func:`_mix`,
  :func:`_small_mm`; under ``torch.compile`` these fuse into the generated kernels instead of one
  library call each), Rodrigues' formula uses ``K^2 = v v^T - |v|^2 I`` (no batched 3x3 matmul),
  cross-product matrices and ``vee`` come from constant tensors / one gather instead of stacks of
  entries, and the rest joints and rest vertices of the shape are one product.

Everything runs under ``torch.inference_mode`` by the callers; nothing here keeps a graph.

Frames and units: the deploy-normalised frame of the model (SMPL axes: y up, facing +z, +x = the
subject's left), positions relative to the root-proxy (back) sensor; metres, radians.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from empose_core.errors import InputError
from empose_core.models.features import build_features
from empose_core.models.lgd import POSE_DIM
from empose_core.sensors.sets import ROOT_PROXY_SENSOR, SENSOR_NAMES
from empose_core.streaming.int8 import INT8_MIN_ELEMENTS, Int8Matrix, addmm, check_weight_format, maybe_int8

NUM_BODY_JOINTS = 22
_EPS = 1e-12  # the clamp of empose_core.sensors.frames.safe_normalize
_LOSS_EPS = 1e-12  # inside the square roots of reconstruction_loss


@dataclass
class RenderResult:
    """Rendered active sensors and body of ``B`` estimates (normalised frame, trans = 0).

    Attributes:
        positions: ``(B, M, 3)`` sensor positions relative to the rendered back sensor (m).
        rotations: ``(B, M, 3, 3)`` sensor rotations.
        joints: ``(B, 22, 3)`` posed joints (root at the rest pelvis J0, trans = 0).
        joint_rotations: ``(B, 22, 3, 3)`` global joint rotations.
        reference: ``(B, 3)`` the rendered back sensor's position (the deploy origin of the render).
        rest_pelvis: ``(B, 3)`` J0(beta).
        pos_residual: ``(B, M)`` ``||p - p^||`` per sensor (m), when measurements were given.
        rot_residual: ``(B, M)`` ``||R - R^||_F`` per sensor, when measurements were given.
        grad_theta: ``(B, 66)`` dL_r/dtheta, when asked for.
        grad_beta: ``(B, 10)`` dL_r/dbeta, when asked for.
    """

    positions: torch.Tensor
    rotations: torch.Tensor
    joints: torch.Tensor
    joint_rotations: torch.Tensor
    reference: torch.Tensor
    rest_pelvis: torch.Tensor
    pos_residual: torch.Tensor | None = None
    rot_residual: torch.Tensor | None = None
    grad_theta: torch.Tensor | None = None
    grad_beta: torch.Tensor | None = None


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return torch.linalg.cross(a, b, dim=-1)


# Products of stacks of 3x3 matrices / 3-vectors. Batched matmul costs more than the work for such
# tiny matrices: few matrices -> one broadcast multiply and a sum (fewest ops); many -> three
# multiply-adds over the inner index (no 27-element temporaries).
_SMALL = 4096


def _mm33(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``a @ b`` for broadcastable stacks of 3x3 matrices."""
    if a.numel() <= _SMALL:
        return (a[..., :, :, None] * b[..., None, :, :]).sum(-2)
    out = a[..., :, 0:1] * b[..., 0:1, :]
    out = torch.addcmul(out, a[..., :, 1:2], b[..., 1:2, :])
    return torch.addcmul(out, a[..., :, 2:3], b[..., 2:3, :])


def _mv3(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``a @ v`` for stacks of 3x3 matrices and 3-vectors."""
    if a.numel() <= _SMALL:
        return (a * v[..., None, :]).sum(-1)
    out = a[..., :, 0] * v[..., 0:1]
    out = torch.addcmul(out, a[..., :, 1], v[..., 1:2])
    return torch.addcmul(out, a[..., :, 2], v[..., 2:3])


def _mtv3(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``a^T @ v`` for stacks of 3x3 matrices and 3-vectors."""
    if a.numel() <= _SMALL:
        return (a * v[..., :, None]).sum(-2)
    out = a[..., 0, :] * v[..., 0:1]
    out = torch.addcmul(out, a[..., 1, :], v[..., 1:2])
    return torch.addcmul(out, a[..., 2, :], v[..., 2:3])


#: Up to this many products a small matrix product is one broadcast multiply and a sum: 2 operations
#: in eager mode (against 5 for the transposes around a matmul), and under ``torch.compile`` a loop
#: fused into the generated kernels instead of a library call per tiny product.
_SMALL_PRODUCT = 16384


def _mix(x: torch.Tensor, m: torch.Tensor) -> torch.Tensor:
    """``out[b, j, c] = sum_k x[b, k, c] m[k, j]`` (``x (B, K, C)``, ``m (K, J)``): one 2-D matmul, or for
    few rows a broadcast product and sum."""
    b, k, c = x.shape
    if b * k * m.shape[1] * c <= _SMALL_PRODUCT:
        return (x[:, :, None, :] * m[None, :, :, None]).sum(1)
    return (x.transpose(1, 2).reshape(b * c, k) @ m).view(b, c, -1).transpose(1, 2)


def _small_mm(a: torch.Tensor, m: torch.Tensor, bias: torch.Tensor | None = None) -> torch.Tensor:
    """``bias + a @ m`` for ``a (B, K)``, ``m (K, N)``: a matmul (``addmm``), except under ``torch.compile``
    for few products, where a broadcast product and sum lets the compiler fuse it with its neighbours."""
    if torch.compiler.is_compiling() and a.numel() * m.shape[1] <= _SMALL_PRODUCT:
        out = (a[:, :, None] * m).sum(1)
        return out if bias is None else out + bias
    return a @ m if bias is None else torch.addmm(bias, a, m)


def skew_basis(dtype: torch.dtype, device) -> torch.Tensor:
    """``E (3, 3, 3)`` with ``(E v).sum(-1) = skew(v)`` (the cross-product matrix, ``E_ijk = -eps_ijk``):
    a product and a sum instead of stacking nine entries."""
    e = torch.zeros(3, 3, 3, dtype=dtype, device=device)
    for i, j, k in ((0, 1, 2), (1, 2, 0), (2, 0, 1)):
        e[i, j, k], e[i, k, j] = -1.0, 1.0
    return e


def _vee_antisymmetric(m: torch.Tensor) -> torch.Tensor:
    """``vee(M - M^T)`` of ``(..., 3, 3)`` matrices: ``(M21 - M12, M02 - M20, M10 - M01)``, ``(..., 3)``."""
    a = m - m.transpose(-1, -2)
    return a[..., [2, 0, 1], [1, 2, 0]]


def _chain_backward(g: torch.Tensor, x: torch.Tensor, gg: torch.Tensor, gx: torch.Tensor,
                    subtree_t: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Kinematic-chain backward with torques (module docstring): the gradients ``gg (B, 22, 3, 3)``
    of the global rotations ``g`` and ``gx (B, 22, 3)`` of the posed joints ``x`` -> the local
    rotation gradients ``(B, 22, 3)`` (joint frames) and the subtree force sums ``s_f (B, 22, 3)``
    (for the shape gradient)."""
    tau = _vee_antisymmetric(_mm33(gg, g.transpose(-1, -2)))
    sums = _mix(torch.cat([tau + _cross(x, gx), gx], -1), subtree_t)  # sums over each subtree
    s_a, s_f = sums[..., :3], sums[..., 3:]
    return _mtv3(g, s_a - _cross(x, s_f)), s_f


def _axis_angle_backward(aa: torch.Tensor, g_local: torch.Tensor) -> torch.Tensor:
    """Local-rotation gradients ``(..., 3)`` to axis-angle gradients: the transposed right Jacobian
    ``g + a aa x g + b aa x (aa x g)`` (series near zero)."""
    phi2 = (aa * aa).sum(-1, keepdim=True)
    small = phi2 < 1e-6
    phi = torch.where(small, torch.ones_like(phi2), phi2).sqrt()
    ca = torch.where(small, 0.5 - phi2 / 24.0, (1.0 - torch.cos(phi)) / (phi * phi))
    cb = torch.where(small, 1.0 / 6.0 - phi2 / 120.0, (phi - torch.sin(phi)) / (phi * phi * phi))
    t1 = _cross(aa, g_local)
    return g_local + ca * t1 + cb * _cross(aa, t1)


def _rodrigues(aa: torch.Tensor, basis: torch.Tensor, eye: torch.Tensor) -> torch.Tensor:
    """:func:`~empose_core.rotations.axis_angle_to_matrix` with ``K^2 = v v^T - |v|^2 I`` in closed form
    (no batched 3x3 matmul): ``R = (1 - b |v|^2) I + a K + b v v^T``; ``basis`` = :func:`skew_basis`,
    ``eye`` the 3x3 identity.
    ``(..., 3)`` rad -> ``(..., 3, 3)``."""
    theta2 = (aa * aa).sum(-1, keepdim=True)[..., None]  # (..., 1, 1)
    small = theta2 < 1e-6
    safe2 = torch.where(small, torch.ones_like(theta2), theta2)
    theta = safe2.sqrt()
    a = torch.where(small, 1.0 - theta2 / 6.0, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24.0, (1.0 - torch.cos(theta)) / safe2)
    k = (aa[..., None, None, :] * basis).sum(-1)
    return (1.0 - b * theta2) * eye + a * k + b * (aa[..., :, None] * aa[..., None, :])


def _normalise(v: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """``safe_normalize`` of :mod:`empose_core.sensors.frames`, and the inverse norm for the backward."""
    inv = (v * v).sum(-1, keepdim=True).clamp_min(_EPS * _EPS).rsqrt()
    return v * inv, inv


def _normalise_backward(out: torch.Tensor, inv: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    # treats every vector as longer than the clamp (true on a body mesh; shorter ones give garbage
    # frames in the forward pass anyway)
    return inv * (g - out * (out * g).sum(-1, keepdim=True))


class LeanRenderer:
    """The active sensors of a body estimate (``SensorRenderer`` of the estimator, deploy mode),
    with the closed-form reconstruction-loss gradient (module docstring).

    Args:
        estimator: an LGD or baseline :class:`~empose_core.models.estimator.Estimator` with
            ``normalisation='deploy'``; its body model, site table and active sensors are used.
        offset_t: ``(12, 3)`` translational offsets (S_ORDER, site frame, metres) or None (zero).
        offset_r: ``(12, 3, 3)`` rotational offsets or None (identity).
    """

    def __init__(self, estimator, offset_t: torch.Tensor | None = None, offset_r: torch.Tensor | None = None):
        bm = estimator.body_model
        vs = estimator.renderer.sensors
        dt, dev = bm.dtype, bm.device
        self.dtype, self.device = dt, dev
        self.active = tuple(int(i) for i in estimator.active)
        if self.active[0] != SENSOR_NAMES.index(ROOT_PROXY_SENSOR):
            raise InputError(f"the lean renderer needs the root-proxy sensor {ROOT_PROXY_SENSOR!r} first in the "
                             f"model's sensors, got {[SENSOR_NAMES[i] for i in self.active]}")
        names = [vs.names[i] for i in self.active]
        sites = vs.sites.select(names)
        ids = sites.subset_vertex_ids()
        pos = {v: i for i, v in enumerate(ids)}
        idt = torch.tensor(ids, dtype=torch.long, device=dev)
        nj = NUM_BODY_JOINTS
        parents = [int(p) for p in bm.data.parents[:nj]]
        parents[0] = -1
        if any(p >= j for j, p in enumerate(parents) if j):
            raise InputError("body model: the first 22 joints must be ordered parents first")
        self.parents = torch.tensor(parents, dtype=torch.long, device=dev)
        # hand joints -> nearest body ancestor (exact for identity hand rotations)
        anc = []
        for j in range(bm.num_joints):
            a = j
            while a >= nj:
                a = int(bm.data.parents[a])
            anc.append(a)
        w = bm.weights[idt]  # (n, J)
        self.weights = torch.zeros(len(ids), nj, dtype=dt, device=dev).index_add_(
            1, torch.tensor(anc, dtype=torch.long, device=dev), w).contiguous()
        self.weights_t = self.weights.t().contiguous()  # (22, n)
        k = bm.num_betas
        self.joint_template = bm.joint_template[:nj].contiguous()
        self.joint_shapedirs = bm.joint_shapedirs.reshape(k, -1, 3)[:, :nj].reshape(k, nj * 3).contiguous()
        cols = (idt[:, None] * 3 + torch.arange(3, device=dev)).reshape(-1)
        self.v_template = bm.v_template[idt].contiguous()
        self.shapedirs = bm.shapedirs[:, cols].contiguous()  # (K, 3n)
        # rest joints and rest subset vertices in one product: [J | V](beta) = template + beta @ dirs
        self.rest_template = torch.cat([self.joint_template.reshape(-1), self.v_template.reshape(-1)])
        self.rest_shapedirs = torch.cat([self.joint_shapedirs, self.shapedirs], 1).contiguous()  # (K, 66 + 3n)
        self.posedirs = None
        if bm.has_posedirs and bm.posedirs.shape[0]:
            self.posedirs = bm.posedirs[: 9 * (nj - 1), cols].contiguous()  # body joints only
        m = len(self.active)
        self.site = torch.tensor([pos[v] for v in sites.vertex_ids], dtype=torch.long, device=dev)
        self.aux = torch.tensor([pos[v] for v in sites.aux_ids], dtype=torch.long, device=dev)
        kmax = max(len(f) for f in sites.ring_faces)
        ring = torch.empty(m, kmax, 3, dtype=torch.long)
        for s, faces in enumerate(sites.ring_faces):
            for i in range(kmax):
                ring[s, i] = torch.tensor([pos[c] for c in faces[i]]) if i < len(faces) else int(self.site[s])
        self.ring = ring.to(dev)
        self.ring_flat = self.ring.reshape(-1)
        self.num_ring = kmax
        scatter_index = torch.cat([self.site, self.aux, self.ring_flat])
        # gradient scatter (site, aux, ring corners -> subset vertices) as a dense 0/1 matrix: one matmul
        self.scatter = torch.zeros(len(ids), len(scatter_index), dtype=dt, device=dev)
        self.scatter[scatter_index, torch.arange(len(scatter_index), device=dev)] = 1.0
        self.scatter_t = self.scatter.t().contiguous()
        # subtree indicator D[j, k] = 1 if k is j or below j; P: rel = P @ J (rel_j = J_j - J_parent)
        d = torch.eye(nj, dtype=dt)
        for j in range(nj - 1, 0, -1):
            d[parents[j]] += d[j]
        d = (d > 0).to(dt)
        self.subtree_t = d.t().contiguous().to(dev)  # right-multiplied: (.., 22) @ D^T = sums over subtrees
        self.subtree = d.contiguous().to(dev)  # (.., 22) @ D = sums over ancestors-or-self
        p = torch.eye(nj, dtype=dt)
        for j in range(1, nj):
            p[j, parents[j]] = -1.0
        self.rel_matrix = p.contiguous().to(dev)
        self.rel_matrix_t = p.t().contiguous().to(dev)
        # pointer doubling for the chain products; slot nj is the identity
        slot = [p_ if p_ >= 0 else nj for p_ in parents] + [nj]
        self.parent_slot = torch.tensor(slot[:nj], dtype=torch.long, device=dev)
        depth = [0] * nj
        for j in range(1, nj):
            depth[j] = depth[parents[j]] + 1
        self.jump_index = []
        anc_of = list(slot)
        span = 1
        while span < max(depth) + 1:
            self.jump_index.append(torch.tensor(anc_of, dtype=torch.long, device=dev))
            anc_of = [anc_of[a] for a in anc_of]
            span *= 2
        self.skew_basis = skew_basis(dt, dev)
        self.eye3 = torch.eye(3, dtype=dt, device=dev)
        self.first_sensor = torch.zeros(m, 1, dtype=dt, device=dev)
        self.first_sensor[0] = 1.0
        self.joint_shapedirs_t = self.joint_shapedirs.t().contiguous()
        self.shapedirs_t = self.shapedirs.t().contiguous()
        self.rest_shapedirs_t = self.rest_shapedirs.t().contiguous()  # (66 + 3n, K)
        self.num_vertices = len(ids)
        self.num_sensors = m
        self.use_positions = bool(estimator.cfg.use_positions)
        self.use_orientations = bool(estimator.cfg.use_orientations)
        self.set_offsets(offset_t, offset_r)

    def set_offsets(self, offset_t: torch.Tensor | None, offset_r: torch.Tensor | None) -> None:
        """Use the subject's offsets ``(12, 3)`` / ``(12, 3, 3)`` (S_ORDER); None = zero / identity."""
        idx = torch.tensor(self.active, dtype=torch.long)
        t = torch.zeros(12, 3, dtype=torch.float64) if offset_t is None else torch.as_tensor(offset_t).double().cpu()
        r = (torch.eye(3, dtype=torch.float64).expand(12, 3, 3) if offset_r is None
             else torch.as_tensor(offset_r).double().cpu())
        if t.shape != (12, 3) or r.shape != (12, 3, 3):
            raise InputError(f"offsets must be (12, 3) and (12, 3, 3) in S_ORDER, got {tuple(t.shape)} and "
                             f"{tuple(r.shape)}")
        if not (bool(torch.isfinite(t).all()) and bool(torch.isfinite(r).all())):
            raise InputError("offsets contain NaN or inf")
        t = t[idx].to(self.dtype).to(self.device).contiguous()
        r = r[idx].to(self.dtype).to(self.device).contiguous()
        if hasattr(self, "offset_t"):  # in place: a compiled caller keeps its graph (same tensors)
            with torch.no_grad():
                self.offset_t.copy_(t)
                self.offset_r.copy_(r)
                self.offset_r_t.copy_(r.transpose(-1, -2))
            return
        self.offset_t, self.offset_r = t, r
        self.offset_r_t = r.transpose(-1, -2).contiguous()

    # -----------------------------------------------------------------------------------------
    def forward_kinematics(self, rloc: torch.Tensor, jr: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Global rotations ``(B, 22, 3, 3)`` and posed joints ``(B, 22, 3)`` (root at J0, trans = 0).

        Same result as :func:`~empose_core.bodymodel.skinning.forward_kinematics` (to float rounding),
        with fewer, larger operations: the chain products by pointer doubling (each round composes
        every joint with its 2^r-th ancestor; 3 rounds for the 8-joint spine-to-wrist path) and
        ``X_j = sum over ancestors-or-self a of G_parent(a) (J_a - J_parent(a))`` as one matmul.
        """
        b = rloc.shape[0]
        eye = self.eye3.expand(b, 1, 3, 3)
        g = torch.cat([rloc, eye], 1)  # slot 22 = identity (the root's "parent")
        for idx in self.jump_index:
            g = _mm33(g.index_select(1, idx), g)
        g = g[:, :NUM_BODY_JOINTS]
        gp = torch.cat([g, eye], 1).index_select(1, self.parent_slot)  # G of each joint's parent
        rel = _mix(jr, self.rel_matrix_t)  # J_j - J_parent(j); J_0 for the root
        w = _mv3(gp, rel)
        x = _mix(w, self.subtree)  # sum over ancestors-or-self
        return g, x, gp, rel

    def render(self, theta: torch.Tensor, beta: torch.Tensor, positions: torch.Tensor | None = None,
               rotations: torch.Tensor | None = None, mask: torch.Tensor | None = None,
               grad: bool = False) -> RenderResult:
        """Render ``theta (B, 66)``, ``beta (B, 10)``; with measurements (``positions (B, M, 3)``,
        ``rotations (B, M, 3, 3)``, ``mask (B, M)``, normalised, zero where masked) also the residuals
        and, with ``grad``, the reconstruction-loss gradients (summed over valid sensors per row)."""
        b = theta.shape[0]
        nj = NUM_BODY_JOINTS
        aa = theta.reshape(b, nj, 3)
        rloc = _rodrigues(aa, self.skew_basis, self.eye3)
        rest = _small_mm(beta, self.rest_shapedirs, self.rest_template)
        jr = rest[:, :nj * 3].view(b, nj, 3)
        vrest = rest[:, nj * 3:].view(b, -1, 3)
        g, x, gp, _ = self.forward_kinematics(rloc, jr)
        if self.posedirs is not None:
            vrest = vrest + ((rloc[:, 1:] - self.eye3).reshape(b, -1) @ self.posedirs).view(b, -1, 3)
        tj = x - _mv3(g, jr)
        gt12 = torch.cat([g, tj[..., None]], -1).view(b, nj, 12)
        blend = (gt12.transpose(1, 2).reshape(b * 12, nj) @ self.weights_t).view(b, 12, -1)  # (B, 12, n)
        blend = blend.view(b, 3, 4, -1)
        v = ((blend[:, :, :3] * vrest.transpose(1, 2)[:, None]).sum(2) + blend[:, :, 3]).transpose(1, 2)  # (B, n, 3)
        # sensor frames at the sites (empose_core.sensors.frames)
        m, k = self.num_sensors, self.num_ring
        q = v.index_select(1, self.site)
        hv = v.index_select(1, self.aux)
        corners = v.index_select(1, self.ring_flat).view(b, m, k, 3, 3)
        ca, cb, cc = corners.unbind(-2)
        e1, e2 = cb - ca, cc - ca
        normal = _cross(e1, e2).sum(-2)
        z, z_inv = _normalise(normal)
        ur = hv - q
        u, u_inv = _normalise(ur)
        yr = _cross(z, u)
        y, y_inv = _normalise(yr)
        xa = _cross(y, z)
        frame = torch.stack([xa, y, z], dim=-1)
        p_abs = q + _mv3(frame, self.offset_t)
        r_hat = _mm33(frame, self.offset_r)
        ref = p_abs[:, 0]
        p_hat = p_abs - ref[:, None]
        out = RenderResult(p_hat, r_hat, x, g, ref, jr[:, 0])
        if positions is None:
            return out
        mk = mask.to(theta.dtype)
        dp = p_hat - positions
        ep = ((dp * dp).sum(-1) + _LOSS_EPS).sqrt()
        dr = r_hat - rotations
        er = ((dr * dr).sum((-1, -2)) + _LOSS_EPS).sqrt()
        out.pos_residual, out.rot_residual = ep, er
        if not grad:
            return out
        # ---- backward: loss -> deploy-relative positions -> offsets -> frames -------------------
        if self.use_orientations:
            g_frame = _mm33((mk / er)[..., None, None] * dr, self.offset_r_t)
        else:
            g_frame = torch.zeros_like(r_hat)
        if self.use_positions:
            gp_rel = (mk / ep)[..., None] * dp
            gp_abs = gp_rel - self.first_sensor * gp_rel.sum(1, keepdim=True)
            g_frame = g_frame + gp_abs[..., :, None] * self.offset_t[:, None, :]
        else:
            gp_abs = torch.zeros_like(p_hat)
        gx, gy, gz = g_frame.unbind(-1)
        gy = gy + _cross(z, gx)
        gz = gz + _cross(gx, y)
        gyr = _normalise_backward(y, y_inv, gy)
        gz = gz + _cross(u, gyr)
        gur = _normalise_backward(u, u_inv, _cross(gyr, z))
        gn = _normalise_backward(z, z_inv, gz)[:, :, None].expand_as(e1)
        ge1 = _cross(e2, gn)
        ge2 = _cross(gn, e1)
        g_corners = torch.stack([-(ge1 + ge2), ge1, ge2], dim=-2).view(b, m * k * 3, 3)
        src = torch.cat([gp_abs - gur, gur, g_corners], 1)
        gv_t = (src.transpose(1, 2).reshape(b * 3, -1) @ self.scatter_t).view(b, 3, -1)  # (B, 3, n) = dL/dv^T
        # ---- skinning --------------------------------------------------------------------------
        v1_t = torch.cat([vrest, torch.ones_like(vrest[..., :1])], -1).transpose(1, 2)  # (B, 4, n)
        g_blend = (gv_t[:, :, None, :] * v1_t[:, None, :, :]).reshape(b, 12, -1)
        g_gt = (g_blend.view(b * 12, -1) @ self.weights).view(b, 12, nj)  # (B, 12, 22)
        g_gt = g_gt.transpose(1, 2).reshape(b, nj, 3, 4)
        g_vrest = (blend[:, :, :3] * gv_t[:, :, None]).sum(1).transpose(1, 2)  # A3^T dL/dv, (B, n, 3)
        gt = g_gt[..., 3]
        gg = g_gt[..., :3] - gt[..., :, None] * jr[..., None, :]
        gjr = -_mtv3(g, gt)
        # ---- kinematic chain (torques) ----------------------------------------------------------
        g_local, s_f = _chain_backward(g, x, gg, gt, self.subtree_t)
        if self.posedirs is not None:
            g_local = g_local + self._posedirs_grad(rloc, g_vrest)
        g_theta = _axis_angle_backward(aa, g_local)
        # ---- shape -------------------------------------------------------------------------------
        g_rel = _mtv3(gp, s_f)
        gjr = gjr + _mix(g_rel, self.rel_matrix)
        g_beta = _small_mm(torch.cat([gjr.reshape(b, -1), g_vrest.reshape(b, -1)], -1), self.rest_shapedirs_t)
        out.grad_theta = g_theta.reshape(b, POSE_DIM)
        out.grad_beta = g_beta
        return out

    def _posedirs_grad(self, rloc: torch.Tensor, g_vrest: torch.Tensor) -> torch.Tensor:
        """Local-rotation gradient of the pose correctives ``(R_j - I) . P`` (body models with posedirs)."""
        b = rloc.shape[0]
        g_feat = (g_vrest.reshape(b, -1) @ self.posedirs.t()).view(b, NUM_BODY_JOINTS - 1, 3, 3)  # dL/dR_j
        # right perturbation dR = R [d]: dL/dd = vee(R^T gR - gR^T R)
        mm = _mm33(rloc[:, 1:].transpose(-1, -2), g_feat)
        tau = _vee_antisymmetric(mm)
        return torch.cat([torch.zeros_like(tau[:, :1]), tau], 1)


# ------------------------------------------------------------------------------------------------
# fused networks


def _fold_linear_bn(layers: list[nn.Module]) -> list[tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]]:
    """(W (out, in), b (out,), prelu slope or None) per Linear of a Sequential, BN folded (eval)."""
    out = []
    i = 0
    while i < len(layers):
        lin = layers[i]
        if not isinstance(lin, nn.Linear):
            raise InputError(f"unexpected layer {type(lin).__name__} in an MLP")
        w = lin.weight.detach().double()
        b = lin.bias.detach().double() if lin.bias is not None else torch.zeros(w.shape[0], dtype=torch.float64)
        i += 1
        slope = None
        if i < len(layers) and isinstance(layers[i], nn.BatchNorm1d):
            bn = layers[i]
            s = bn.weight.detach().double() / (bn.running_var.detach().double() + bn.eps).sqrt()
            w = w * s[:, None]
            b = (b - bn.running_mean.detach().double()) * s + bn.bias.detach().double()
            i += 1
        if i < len(layers) and isinstance(layers[i], nn.PReLU):
            pr = layers[i]
            if pr.weight.numel() != 1:
                raise InputError("the fused MLP expects PReLU layers with one shared slope")
            slope = pr.weight.detach().double().reshape(())
            i += 1
        while i < len(layers) and isinstance(layers[i], (nn.Dropout, nn.Identity)):
            i += 1
        out.append((w, b, slope))
    return out


class FusedMLPPair:
    """Two :class:`~empose_core.models.layers.MLP` s with the same input and hidden sizes, evaluated
    together (eval semantics); ``__call__(z (B, D)) -> (out_a (B, A), out_b (B, B'))``.

    ``const_dim``: the inputs of an LGD iteration MLP are ``[x | theta, beta, grad...]`` with the
    features ``x`` the same in every iteration; :meth:`constant` computes their part of the first
    layer once (``b0 + x W0[:const_dim]``) and :meth:`iterate` adds the rest, so the N iterations read
    the first ``const_dim`` rows of ``W0`` once instead of N times (same result to float rounding).
    """

    def __init__(self, mlp_a: nn.Module, mlp_b: nn.Module, dtype: torch.dtype, device, const_dim: int = 0,
                 weights: str = "float32"):
        la, lb = _fold_linear_bn(list(mlp_a.net)), _fold_linear_bn(list(mlp_b.net))
        if len(la) != len(lb) or len(la) < 2 or any(a[0].shape != b[0].shape for a, b in zip(la[:-1], lb[:-1])):
            raise InputError("FusedMLPPair: the two MLPs must have the same depth and hidden sizes")
        f = dict(dtype=dtype, device=device)
        self.hidden = la[0][0].shape[0]
        self.out_a, self.out_b = la[-1][0].shape[0], lb[-1][0].shape[0]
        self.w0 = torch.cat([la[0][0], lb[0][0]], 0).t().contiguous().to(**f)  # (D, 2H)
        self.b0 = torch.cat([la[0][1], lb[0][1]]).to(**f)
        if not 0 <= const_dim < self.w0.shape[0]:
            raise InputError(f"FusedMLPPair: const_dim {const_dim} out of range for {self.w0.shape[0]} inputs")
        self.const_dim = const_dim
        self.w0_const = maybe_int8(self.w0[:const_dim].contiguous(), weights)  # (const_dim, 2H)
        self.w0_var = maybe_int8(self.w0[const_dim:].contiguous(), weights)  # (D - const_dim, 2H)
        # the first MLP's columns alone: an LGD step that holds the shape never uses the second output
        self.w0_const_a = maybe_int8(self.w0[:const_dim, :self.hidden].contiguous(), weights)
        self.w0_var_a = maybe_int8(self.w0[const_dim:, :self.hidden].contiguous(), weights)
        self.w0 = maybe_int8(self.w0, weights)
        self.slope0 = torch.cat([la[0][2].expand(self.hidden), lb[0][2].expand(self.hidden)]).to(**f)
        # float: the two hidden layers of a depth in one batched product; int8: two weight-only products
        self.int8_hidden = weights == "int8" and la[1][0].numel() >= INT8_MIN_ELEMENTS if len(la) > 2 else False
        self.hidden_layers = []
        for (wa, ba, sa), (wb, bb, sb) in zip(la[1:-1], lb[1:-1]):
            if self.int8_hidden:
                w = (Int8Matrix(wa.t().to(**f)), Int8Matrix(wb.t().to(**f)))
            else:
                w = torch.stack([wa.t(), wb.t()]).contiguous().to(**f)  # (2, H, H)
            self.hidden_layers.append((w, torch.stack([ba, bb])[:, None].to(**f),  # (2, 1, H)
                                       torch.stack([sa, sb]).reshape(2, 1, 1).to(**f)))
        # output layers apart (no zero padding of the smaller one to read)
        self.w_a, self.b_a = la[-1][0].t().contiguous().to(**f), la[-1][1].to(**f)  # (H, A), (A,)
        self.w_b, self.b_b = lb[-1][0].t().contiguous().to(**f), lb[-1][1].to(**f)  # (H, B'), (B',)

    def _rest(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        b = h.shape[0]
        h = torch.nn.functional.prelu(h, self.slope0).view(b, 2, self.hidden).transpose(0, 1)
        for w, bias, slope in self.hidden_layers:
            if self.int8_hidden:
                h = torch.stack([w[0].addmm(bias[0], h[0]), w[1].addmm(bias[1], h[1])])
            else:
                h = torch.baddbmm(bias, h, w)
            h = torch.where(h > 0, h, h * slope)
        return torch.addmm(self.b_a, h[0], self.w_a), torch.addmm(self.b_b, h[1], self.w_b)

    def __call__(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self._rest(addmm(self.b0, z, self.w0))

    def constant(self, x: torch.Tensor) -> torch.Tensor:
        """``b0 + x W0[:const_dim]`` ``(B, 2H)`` of the constant inputs ``x (B, const_dim)``."""
        return addmm(self.b0, x, self.w0_const)

    def iterate(self, const: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The outputs for inputs ``[x | z]`` from ``const = constant(x)`` and ``z (B, D - const_dim)``."""
        return self._rest(addmm(const, z, self.w0_var))

    def constant_a(self, x: torch.Tensor) -> torch.Tensor:
        """The first MLP's part of :meth:`constant`: ``(B, H)``."""
        return addmm(self.b0[:self.hidden], x, self.w0_const_a)

    def iterate_a(self, const_a: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The first MLP's output of :meth:`iterate` alone, from ``const_a = constant_a(x)``: ``(B, A)``.
        Reads half the weights: what an LGD step with the shape held needs (its shape update is dropped)."""
        h = torch.nn.functional.prelu(addmm(const_a, z, self.w0_var_a), self.slope0[:self.hidden])
        for w, bias, slope in self.hidden_layers:
            h = w[0].addmm(bias[0], h) if self.int8_hidden else torch.addmm(bias[0], h, w[0])
            h = torch.where(h > 0, h, h * slope[0])
        return torch.addmm(self.b_a, h, self.w_a)


def lgd_steps(mlps: FusedMLPPair | None, x: torch.Tensor, theta: torch.Tensor, beta: torch.Tensor,
              num_iterations: int, step_size: float, grad, hold_shape: bool) -> tuple[torch.Tensor, torch.Tensor]:
    """``num_iterations`` learned-gradient-descent steps of the iteration MLPs ``mlps`` from
    ``theta (B, 66)``, ``beta (B, 10)`` for the constant inputs ``x (B, const_dim)``.

    ``grad(theta, beta) -> (g_theta, g_beta)``: the loss gradient the MLPs see (None: a model without
    gradient inputs). ``hold_shape``: beta stays as given and only the pose MLP is evaluated (its
    shape update would be dropped).
    """
    if not num_iterations:
        return theta, beta
    const = mlps.constant_a(x) if hold_shape else mlps.constant(x)
    for _ in range(num_iterations):
        z = [theta, beta]
        if grad is not None:
            z += list(grad(theta, beta))
        if hold_shape:
            theta = theta + step_size * mlps.iterate_a(const, torch.cat(z, -1))
        else:
            d_theta, d_beta = mlps.iterate(const, torch.cat(z, -1))
            theta = theta + step_size * d_theta
            beta = beta + step_size * d_beta
    return theta, beta


def _iteration_const_dim(pose_mlp: nn.Module, shape_mlp: nn.Module, use_gradient: bool) -> int:
    """Width of the constant part ``x`` of an LGD iteration MLP's input ``[x, theta, beta(, grads)]``."""
    lin = [[m for m in mlp.net if isinstance(m, nn.Linear)] for mlp in (pose_mlp, shape_mlp)]
    per_step = lin[0][-1].out_features + lin[1][-1].out_features  # theta and beta (and their gradients)
    return lin[0][0].in_features - per_step * (2 if use_gradient else 1)


class LeanLSTM:
    """``nn.LSTM`` (batch_first, unidirectional) stepped one frame at a time by hand, or run over a
    chunk by the module itself. State: ``(h, c)`` each ``(layers, B, H)``, as ``nn.LSTM``."""

    def __init__(self, lstm: nn.LSTM, dtype: torch.dtype, device, weights: str = "float32"):
        if lstm.bidirectional or not lstm.batch_first or lstm.proj_size:
            raise InputError("LeanLSTM: needs a unidirectional batch_first LSTM without projections")
        self.module = lstm
        self.layers = lstm.num_layers
        hdim = self.hidden = lstm.hidden_size
        perm = torch.cat([torch.arange(0, 2 * hdim), torch.arange(3 * hdim, 4 * hdim), torch.arange(2 * hdim, 3 * hdim)])
        self.w_cat, self.bias = [], []  # per layer [W_ih; W_hh]^T (D + H, 4H): one product per layer
        f = dict(dtype=dtype, device=device)
        for layer in range(self.layers):
            wi = getattr(lstm, f"weight_ih_l{layer}").detach()[perm]
            wh = getattr(lstm, f"weight_hh_l{layer}").detach()[perm]
            b = torch.zeros(4 * hdim, dtype=wi.dtype)
            if lstm.bias:
                b = (getattr(lstm, f"bias_ih_l{layer}").detach() + getattr(lstm, f"bias_hh_l{layer}").detach())[perm]
            self.w_cat.append(maybe_int8(torch.cat([wi, wh], 1).t().contiguous().to(**f), weights))
            self.bias.append(b.to(**f))
        self.int8 = any(isinstance(w, Int8Matrix) for w in self.w_cat)

    def zero_state(self, b: int, dtype: torch.dtype, device) -> tuple[torch.Tensor, torch.Tensor]:
        z = torch.zeros(self.layers, b, self.hidden, dtype=dtype, device=device)
        return z, z.clone()

    def step(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None):
        """One frame: ``x (B, D)`` -> ``h (B, H)`` of the last layer, new state."""
        if state is None:
            state = self.zero_state(x.shape[0], x.dtype, x.device)
        h0, c0 = state
        hs, cs = [], []
        hdim = self.hidden
        inp = x
        for layer in range(self.layers):
            gates = addmm(self.bias[layer], torch.cat([inp, h0[layer]], -1), self.w_cat[layer])
            sig = torch.sigmoid(gates[:, :3 * hdim])
            gg = torch.tanh(gates[:, 3 * hdim:])
            c = torch.addcmul(sig[:, hdim:2 * hdim] * c0[layer], sig[:, :hdim], gg)
            h = sig[:, 2 * hdim:] * torch.tanh(c)
            hs.append(h)
            cs.append(c)
            inp = h
        return inp, (torch.stack(hs), torch.stack(cs))

    def sequence(self, x: torch.Tensor, state: tuple[torch.Tensor, torch.Tensor] | None):
        """A chunk of one stream: ``x (T, D)`` -> ``h (T, H)``, new state (``nn.LSTM``; int8 weights: frame by
        frame with :meth:`step`, the same products as streaming)."""
        if self.int8:
            hs = []
            for row in x.split(1):
                h, state = self.step(row, state)
                hs.append(h)
            return torch.cat(hs), state
        h, state = self.module(x[None], state)
        return h[0], state


class LeanModel:
    """Inference of an :class:`~empose_core.models.estimator.Estimator` (LGD RNN, LGD, or a causal
    baseline) on ``B`` rows at once, without autograd (module docstring).

    Args:
        estimator: the estimator (its network is read, not modified; eval semantics).
        offset_t, offset_r: the subject's offsets, ``(12, 3)`` / ``(12, 3, 3)`` (S_ORDER) or None.
        weights: ``'float32'`` (the network as trained) or ``'int8'`` (the LSTM and LGD MLP matrices as
            weight-only int8, :mod:`empose_core.streaming.int8`: faster at batch 1, slightly different).
    """

    def __init__(self, estimator, offset_t: torch.Tensor | None = None, offset_r: torch.Tensor | None = None,
                 weights: str = "float32"):
        cfg = estimator.cfg
        if cfg.normalisation != "deploy":
            raise InputError(f"model normalisation {cfg.normalisation!r}: streaming needs a model trained with "
                             "'deploy' normalisation (the 'paper' normalisation uses ground truth)")
        if cfg.is_offline_only:
            raise InputError("a bidirectional BiRNN needs future frames; it cannot run live (train it with "
                             "model.causal: true)")
        net = estimator.net
        ref = next(net.parameters())
        self.dtype, self.device = ref.dtype, ref.device
        self.weights = check_weight_format(weights, self.device, self.dtype)
        if weights == "int8" and not cfg.is_lgd:
            raise InputError(f"weights='int8' is implemented for LGD models, not for a {cfg.kind} model")
        self.cfg = cfg
        self.kind = cfg.kind
        self.estimator = estimator
        self.renderer = LeanRenderer(estimator, offset_t, offset_r)
        self.num_sensors = self.renderer.num_sensors
        f = dict(dtype=self.dtype, device=self.device)
        self.lstm = None
        self.init_mlps = None
        self.iter_mlps = None
        if cfg.is_lgd:
            lc = net.cfg
            self.num_iterations = lc.num_iterations
            self.step_size = float(lc.step_size)
            self.use_gradient = bool(lc.use_gradient)
            if lc.use_rnn:
                self.lstm = LeanLSTM(net.rnn, **f, weights=weights)
                w = torch.cat([net.pose_init.weight.detach(), net.shape_init.weight.detach()], 0)
                b = torch.cat([net.pose_init.bias.detach(), net.shape_init.bias.detach()], 0)
                self.init_w, self.init_b = w.t().contiguous().to(**f), b.to(**f)
            else:
                self.init_mlps = FusedMLPPair(net.pose_init, net.shape_init, **f, weights=weights)
            const_dim = _iteration_const_dim(net.pose_iter, net.shape_iter, self.use_gradient)
            self.iter_mlps = FusedMLPPair(net.pose_iter, net.shape_iter, **f, const_dim=const_dim, weights=weights)
        else:
            self.num_iterations = 0

    @property
    def recurrent(self) -> bool:
        return self.lstm is not None or self.kind == "birnn"

    def set_offsets(self, offset_t, offset_r) -> None:
        self.renderer.set_offsets(offset_t, offset_r)

    def features(self, positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
        """``(B, M, 3)``, ``(B, M, 3, 3)``, ``(B, M)`` -> ``(B, D)`` (zero-filled inputs expected)."""
        c = self.cfg
        return build_features(positions, rotations, mask, c.use_positions, c.use_orientations, c.use_mask)

    def initial(self, x: torch.Tensor, state, sequence: bool = False):
        """Omega^0 of ``B`` rows: ``x (B, D)``; ``sequence=True`` treats the rows as consecutive frames
        of one stream (batched LSTM); returns theta0 ``(B, 66)``, beta0 ``(B, 10)``, state."""
        if self.lstm is not None:
            h, state = self.lstm.sequence(x, state) if sequence else self.lstm.step(x, state)
            o = torch.addmm(self.init_b, h, self.init_w)
            return o[:, :POSE_DIM], o[:, POSE_DIM:], state
        if self.init_mlps is not None:
            th, be = self.init_mlps(x)
            return th, be, None
        # causal baselines: their modules directly, the shape head per frame (no window average)
        net = self.estimator.net
        if self.kind == "birnn":
            h, state = net.rnn(x[None] if sequence else x[:, None], state)
            h = h[0] if sequence else h[:, 0]
        else:
            h = net.blocks(net.inp(x))
        return net.pose(h), net.shape.mlp(h), state

    def frame_core(self, pos: torch.Tensor, rot: torch.Tensor, mask: torch.Tensor, h: torch.Tensor | None,
                   c: torch.Tensor | None, fixed: bool, mean_beta: torch.Tensor, mean_beta0: torch.Tensor,
                   deviation: torch.Tensor, rate: torch.Tensor, fit: tuple[torch.Tensor, ...] | None = None
                   ) -> tuple[torch.Tensor, ...]:
        """One frame of one stream as a pure tensor function (``torch.compile``-able: no Python state;
        ``fixed`` is a constant of the compiled graph, so a stream uses two graphs).

        Args:
            pos ``(1, M, 3)``, rot ``(1, M, 3, 3)``, mask ``(1, M)``: normalised, zero-filled inputs.
            h, c: LSTM state ``(L, 1, H)`` (None for non-recurrent models).
            fixed: hold the shape at ``mean_beta + deviation'`` with
                ``deviation' = deviation + rate (beta0 - mean_beta0 - deviation)`` (EMA; ``rate`` = 0
                for 'freeze'); the LGD steps then evaluate only the pose MLP. False = free shape (warm-up).
            fit: ``(positions (1, M, 3), rotations (1, M, 3, 3), weights (1, M))``: the readings the LGD
                steps fit instead of the inputs (missing sensors filled in, :mod:`empose_core.models.denoised`);
                the network's features and the residuals stay those of the inputs. None: the inputs.
        Returns:
            theta, beta, beta0, deviation', the final render's positions, rotations, joints,
            joint_rotations, reference, rest_pelvis, pos_residual, rot_residual, h, c.
        """
        x = self.features(pos, rot, mask)
        theta, beta0, state = self.initial(x, None if h is None else (h, c))
        dev = deviation + rate * (beta0 - mean_beta0 - deviation)
        beta = mean_beta + dev if fixed else beta0
        theta, beta = self._steps(x, *(fit if fit is not None else (pos, rot, mask)), theta, beta, fixed)
        fin = self.renderer.render(theta, beta, pos, rot, mask)
        h, c = (None, None) if state is None else state
        return (theta, beta, beta0, dev, fin.positions, fin.rotations, fin.joints, fin.joint_rotations, fin.reference,
                fin.rest_pelvis, fin.pos_residual, fin.rot_residual, h, c)

    def _steps(self, x: torch.Tensor, positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
               theta: torch.Tensor, beta: torch.Tensor, hold_shape: bool) -> tuple[torch.Tensor, torch.Tensor]:
        """The N LGD steps from (theta, beta); ``hold_shape``: keep beta (only the pose MLP is evaluated)."""
        if not self.num_iterations:  # the baselines
            return theta, beta

        def grad(th, be):
            res = self.renderer.render(th, be, positions, rotations, mask, grad=True)
            return res.grad_theta, res.grad_beta

        return lgd_steps(self.iter_mlps, x, theta, beta, self.num_iterations, self.step_size,
                         grad if self.use_gradient else None, hold_shape)

    def refine(self, x: torch.Tensor, positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
               theta: torch.Tensor, beta: torch.Tensor, fixed_beta: torch.Tensor | None = None
               ) -> tuple[torch.Tensor, torch.Tensor, RenderResult]:
        """The N LGD steps from (theta, beta) and the final render (with residuals).

        ``fixed_beta`` ``(B, 10)``: hold the shape at this value (the steps still see its gradient,
        their shape update is dropped). Returns theta ``(B, 66)``, beta ``(B, 10)``, the final render."""
        if fixed_beta is not None:
            beta = fixed_beta
        theta, beta = self._steps(x, positions, rotations, mask, theta, beta, fixed_beta is not None)
        final = self.renderer.render(theta, beta, positions, rotations, mask, grad=False)
        return theta, beta, final
