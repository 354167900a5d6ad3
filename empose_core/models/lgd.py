"""Learned gradient descent (LGD) for fitting the body model to EM measurements (EM-POSE).

LGD RNN (the paper's best model): a 2x512 LSTM gives the initial estimate Omega^0 = (theta^0, beta^0)
per frame; then N steps, each rendering the virtual sensors of the current estimate, taking the
gradient of the reconstruction loss L_r with respect to (theta, beta), and feeding
z = [x, theta, beta, dL_r/dtheta, dL_r/dbeta] to two shared MLPs whose outputs update the estimate:
Omega <- Omega + alpha * Delta Omega. The no-RNN variant ("LGD") replaces the LSTM by two per-frame MLPs.

theta is 66 axis-angle numbers [root (3) | 21 body joints (63)] in the normalised frame; beta is
10 shape coefficients. The gradient is computed explicitly with ``torch.autograd.grad`` on the
rendered sensors only, so it never leaks into the weight gradients. The reference implementation
called ``.backward()`` inside the forward pass, which silently added sum_i L_r(Omega^i) with weight 1
to the training loss (reference-spec 5.2); ``LGDConfig.faithful_leaked_recon`` reproduces that by
adding the same term explicitly to the loss (see ``empose_core.models.losses``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from empose_core.models.features import input_size
from empose_core.models.layers import MLP

POSE_DIM = 66
SHAPE_DIM = 10


@dataclass
class LGDConfig:
    num_sensors: int = 6
    use_positions: bool = True
    use_orientations: bool = True
    use_mask: bool = False          # reference: False (missing sensors are only zero-filled)
    use_rnn: bool = True            # False = the "no RNN" ablation (LGD)
    rnn_hidden: int = 512
    rnn_layers: int = 2
    hidden: int = 512
    num_blocks: int = 2
    num_iterations: int = 2         # N: 2 for 6 sensors, 4 for 12
    step_size: float = 0.1          # alpha
    input_dropout: float = 0.0
    mlp_dropout: float = 0.0
    batch_norm: bool = True
    average_shape: bool = True      # beta averaged over the frames of a window
    use_gradient: bool = True
    faithful_leaked_recon: bool = False
    # IK stage only (the "sensors" are the 22 joints): theta^0 = the local rotations read off the input
    # joint orientations (analytic_pose) and beta^0 = the least-squares shape of the input joints' bones
    # for that pose (shape_from_joints), each plus the initial MLP's correction, instead of the MLPs alone.
    analytic_init: bool = False

    @property
    def input_dim(self) -> int:
        return input_size(self.num_sensors, self.use_positions, self.use_orientations, self.use_mask)

    @property
    def iter_dim(self) -> int:
        extra = (POSE_DIM + SHAPE_DIM) * (2 if self.use_gradient else 1)
        return self.input_dim + extra


def analytic_pose(rotations: torch.Tensor) -> torch.Tensor:
    """Axis-angle pose ``(..., 66)`` whose forward kinematics gives the global joint orientations
    ``rotations`` ``(..., 22, 3, 3)`` (SMPL body tree, any common frame): theta_0 = log(R_0) and
    theta_j = log(R_parent(j)^T R_j). Orientations that are not exact rotations (a network's output)
    are read as given; the result is the pose the IK starts from."""
    from empose_core.bodymodel.skeleton import SMPL_BODY_PARENTS
    from empose_core.rotations import matrix_to_axis_angle

    parents = list(SMPL_BODY_PARENTS)
    parent_r = rotations[..., [max(p, 0) for p in parents], :, :]
    local = parent_r.transpose(-1, -2) @ rotations
    local = torch.cat([rotations[..., :1, :, :], local[..., 1:, :, :]], dim=-3)
    return matrix_to_axis_angle(local).flatten(-2)


#: Ridge weight (per frame, m^2) of :func:`shape_from_joints`: a prior ``lambda ||beta||^2`` against
#: fitting joint noise with extreme shapes (one unit of beta moves a joint by a few cm).
SHAPE_RIDGE = 1e-4


def solve_shape(x0: torch.Tensor, dirs: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None = None,
                ridge: float = SHAPE_RIDGE) -> torch.Tensor:
    """Least-squares shape of joints that are affine in beta for a fixed pose.

    ``x0 (N, T, K)`` the fitted quantities at beta = 0 (e.g. the rest bones), ``dirs (N, T, K, 10)`` their
    derivative with respect to beta (exact: bones and joints are linear in the rest joints),
    ``target (N, T, K)`` the values to fit,
    ``weight (N, T)`` per-frame weights (e.g. the frame mask; default all 1). Solves
    ``min_beta sum_t w_t ||x0_t + dirs_t beta - target_t||^2 + ridge * sum_t w_t ||beta||^2`` per row n:
    returns ``(N, 10)``.
    """
    w = torch.ones(x0.shape[:2], dtype=x0.dtype, device=x0.device) if weight is None else weight.to(x0.dtype)
    wd = dirs * w[..., None, None]
    a = (wd.transpose(-1, -2) @ dirs).sum(1)  # (N, 10, 10)
    b = (wd.transpose(-1, -2) @ (target - x0)[..., None]).sum(1)[..., 0]  # (N, 10)
    k = dirs.shape[-1]
    reg = ridge * w.sum(1).clamp_min(1.0)[:, None, None] * torch.eye(k, dtype=x0.dtype, device=x0.device)
    return torch.linalg.solve(a + reg, b)


def shape_from_joints(theta: torch.Tensor, joints: torch.Tensor, render, frame_mask: torch.Tensor | None = None,
                      per_window: bool = True) -> torch.Tensor:
    """The least-squares shape (:func:`solve_shape`) of joints ``(N, T, 22, 3)`` for poses ``theta (N, T, 66)``,
    fitted to the joints' bones rather than to the joints themselves.

    ``render`` is the IK's joint renderer; its ``bone_basis(theta (B, 66), joints (B, 22, 3))`` gives the
    rest bones at beta = 0, their derivative with respect to beta and the joints' bones in their
    parents' rest frames (see :class:`~empose_core.models.two_stage.JointRenderer`). Bones make the fit
    independent of where the joints are (an offset of the whole skeleton changes nothing) and local (an
    error of one joint moves its own bones, not every joint below it in the chain); on a validation set
    with dropouts this cut the two-stage MPJPE by ~2 mm against fitting the joints. ``per_window``: one
    shape per window (over the frames of ``frame_mask``), else one per frame. Returns ``(N, T, 10)``; no
    gradient flows through it.
    """
    basis = getattr(render, "bone_basis", None)
    if basis is None:
        raise ValueError("analytic_init: the renderer has no bone_basis (the IK's JointRenderer has)")
    n, t = theta.shape[:2]
    with torch.no_grad():
        x0, dirs, tgt = basis(theta.detach().reshape(n * t, POSE_DIM), joints.detach().reshape(n * t, -1, 3))
        if per_window:
            fm = None if frame_mask is None else frame_mask.reshape(n, t)
            beta = solve_shape(x0.reshape(n, t, -1), dirs.reshape(n, t, x0.shape[-1], -1), tgt.reshape(n, t, -1), fm)
            return beta[:, None].expand(n, t, beta.shape[-1])
        beta = solve_shape(x0[:, None], dirs[:, None], tgt[:, None])
        return beta.reshape(n, t, -1)


def reconstruction_loss(pos: torch.Tensor, rot: torch.Tensor, pos_hat: torch.Tensor,
                        rot_hat: torch.Tensor, mask: torch.Tensor,
                        use_positions: bool = True, use_orientations: bool = True) -> torch.Tensor:
    """Per-frame sensor reconstruction loss L_r (reference-spec 5.2), summed over valid sensors.

    sum_s m_s (||p_s - p^_s||_2 [m] + ||R_s - R^_s||_F). Shapes: pos ``(B, M, 3)``, rot ``(B, M, 3, 3)``,
    mask ``(B, M)`` (bool, or float weights); returns ``(B,)``. Unlike the reference (which zeroes a frame when any sensor is
    missing) each missing sensor is dropped individually.
    """
    m = mask.to(pos.dtype)
    out = torch.zeros(pos.shape[:-2], dtype=pos.dtype, device=pos.device)
    if use_positions:
        out = out + (((pos - pos_hat) ** 2).sum(-1) + 1e-12).sqrt().mul(m).sum(-1)
    if use_orientations:
        out = out + (((rot - rot_hat) ** 2).sum((-1, -2)) + 1e-12).sqrt().mul(m).sum(-1)
    return out


class LGDModel(nn.Module):
    """LGD RNN (``use_rnn=True``) or LGD (``use_rnn=False``).

    ``forward`` needs a renderer: a callable ``render(theta (B, 66), beta (B, 10)) -> (positions
    (B, M, 3), rotations (B, M, 3, 3), joints (B, 22, 3))`` that gives the model's active sensors in
    the same normalised frame as the measurements (see ``empose_core.models.render``).
    """

    def __init__(self, cfg: LGDConfig):
        super().__init__()
        self.cfg = cfg
        d = cfg.input_dim
        if cfg.use_rnn:
            self.input_dropout = nn.Dropout(cfg.input_dropout) if cfg.input_dropout > 0 else nn.Identity()
            self.rnn = nn.LSTM(d, cfg.rnn_hidden, cfg.rnn_layers, batch_first=True)
            self.pose_init = nn.Linear(cfg.rnn_hidden, POSE_DIM)
            self.shape_init = nn.Linear(cfg.rnn_hidden, SHAPE_DIM)
        else:
            self.pose_init = MLP(d, POSE_DIM, cfg.hidden, cfg.num_blocks, cfg.mlp_dropout, cfg.batch_norm)
            self.shape_init = MLP(d, SHAPE_DIM, cfg.hidden, cfg.num_blocks, cfg.mlp_dropout, cfg.batch_norm)
            if cfg.analytic_init:
                if cfg.num_sensors != 22 or not cfg.use_orientations:
                    raise ValueError("analytic_init needs the 22 joints with orientations as input (the IK stage)")
                for mlp in (self.pose_init, self.shape_init):  # start as the analytic pose and shape exactly
                    nn.init.zeros_(mlp.net[-1].weight)
                    nn.init.zeros_(mlp.net[-1].bias)
        self.pose_iter = MLP(cfg.iter_dim, POSE_DIM, cfg.hidden, cfg.num_blocks, cfg.mlp_dropout, cfg.batch_norm)
        self.shape_iter = MLP(cfg.iter_dim, SHAPE_DIM, cfg.hidden, cfg.num_blocks, cfg.mlp_dropout, cfg.batch_norm)

    def initial_estimate(self, x: torch.Tensor, state=None):
        """Omega^0 from the features ``x`` ``(N, T, D)``; returns theta ``(N, T, 66)``, beta ``(N, T, 10)``, state."""
        if self.cfg.use_rnn:
            h, state = self.rnn(self.input_dropout(x), state)
            return self.pose_init(h), self.shape_init(h), state
        return self.pose_init(x), self.shape_init(x), None

    @staticmethod
    def _average(beta: torch.Tensor, frame_mask: torch.Tensor | None) -> torch.Tensor:
        if frame_mask is None:
            return beta.mean(1, keepdim=True).expand_as(beta)
        w = frame_mask.to(beta.dtype)[..., None]
        return ((beta * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)).expand_as(beta)

    def forward(self, x: torch.Tensor, positions: torch.Tensor, rotations: torch.Tensor,
                mask: torch.Tensor, render, state=None, frame_mask: torch.Tensor | None = None):
        """Run the initial estimate and N LGD steps on a window.

        Args:
            x: ``(N, T, D)`` input features (``build_features`` of the measurements below).
            positions: ``(N, T, M, 3)`` normalised measured positions (metres).
            rotations: ``(N, T, M, 3, 3)`` normalised measured rotations.
            mask: ``(N, T, M)`` bool sensor validity, or float weights of the sensors in the
                reconstruction loss (``models.denoised``: substituted readings at a weight below 1).
            render: see the class docstring; called on ``N*T`` rows.
            state: LSTM state carried over from the previous chunk of the same sequences.
            frame_mask: ``(N, T)`` bool, False for padding frames (excluded from shape averaging).
        Returns:
            dict with ``theta`` ``(N, T, 66)``, ``beta`` ``(N, T, 10)``, ``joints`` ``(N, T, 22, 3)``,
            ``history`` (list of N+1 tuples (theta, beta, positions, rotations, joints)), ``state``.
        """
        cfg = self.cfg
        n, t = x.shape[:2]
        theta, beta, state = self.initial_estimate(x, state)
        if cfg.analytic_init:
            theta = theta + analytic_pose(rotations)
            beta = beta + shape_from_joints(theta, positions, render, frame_mask, per_window=cfg.average_shape)
        if cfg.average_shape:
            beta = self._average(beta, frame_mask)
        flat = lambda a: a.reshape((n * t,) + a.shape[2:])  # noqa: E731
        xf, pf, rf, mf = flat(x), flat(positions), flat(rotations), flat(mask)
        theta_f, beta_f = flat(theta), flat(beta)
        history = []
        for i in range(cfg.num_iterations + 1):
            last = i == cfg.num_iterations
            with torch.enable_grad():
                if not torch.is_grad_enabled() or not theta_f.requires_grad:
                    # Inference: differentiate the render with respect to detached leaves.
                    theta_f = theta_f.detach().requires_grad_(cfg.use_gradient and not last)
                    beta_f = beta_f.detach().requires_grad_(cfg.use_gradient and not last)
                p_hat, r_hat, j_hat = render(theta_f, beta_f)
                history.append((theta_f, beta_f, p_hat, r_hat, j_hat))
                if last:
                    break
                z = [xf, theta_f.detach(), beta_f.detach()]
                if cfg.use_gradient:
                    loss = reconstruction_loss(pf, rf, p_hat, r_hat, mf,
                                               cfg.use_positions, cfg.use_orientations).sum()
                    g_theta, g_beta = torch.autograd.grad(loss, [theta_f, beta_f], retain_graph=self.training)
                    z += [g_theta.detach(), g_beta.detach()]
            z = torch.cat(z, dim=-1)
            d_theta = self.pose_iter(z)
            d_beta = self.shape_iter(z)
            if cfg.average_shape:
                d_beta = flat(self._average(d_beta.reshape(n, t, SHAPE_DIM), frame_mask))
            theta_f = theta_f + cfg.step_size * d_theta
            beta_f = beta_f + cfg.step_size * d_beta
        theta_f, beta_f, _, _, j_hat = history[-1]
        if not self.training:
            history = [tuple(h.detach() for h in entry) for entry in history]
            theta_f, beta_f, j_hat = theta_f.detach(), beta_f.detach(), j_hat.detach()
        return {
            "theta": theta_f.reshape(n, t, POSE_DIM),
            "beta": beta_f.reshape(n, t, SHAPE_DIM),
            "joints": j_hat.reshape(n, t, -1, 3),
            "history": history,
            "state": state,
        }
