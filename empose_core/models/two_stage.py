"""Two-stage denoiser of EM-POSE (supplement section 9, Fig. 11): joint mapper + LGD IK.

Stage one, the **joint mapper**, maps (possibly incomplete) EM measurements to the 22 SMPL body
joint positions J_t and joint orientations R_t. It is a 2-layer LSTM (bidirectional for offline
use, unidirectional ``causal`` for live use), trained with random sensor removal
(``data.noise: joint_mapper``) and supervised directly with the ground-truth joints and
orientations. Stage two, the **IK**, lifts (J_t, R_t) to SMPL pose and shape with learned
gradient descent: it is an :class:`~empose_core.models.lgd.LGDModel` whose "sensors" are the 22
joints (position + orientation) and whose renderer is the body model's forward kinematics. The IK
trains on ground-truth joints with Gaussian input noise (``data.ik_noise_m``/``ik_noise_rad``).
The stages train independently (``two_stage_12_mapper`` / ``two_stage_12_ik``) and are combined
into one ``two_stage`` checkpoint with ``empose model combine``.

Frames and units: everything is in the model's normalised frame (SMPL axes, y up), metres.
Joint positions are those of FK(theta, beta) with trans = 0 (the pelvis sits at J0(beta)), like
the training targets ``batch['joints']``; joint orientations are the global (chain-accumulated)
joint rotations in the normalised frame, i.e. relative to the normalisation frame (the GT root
with ``paper`` normalisation: root-relative as in the supplement; the back sensor's heading frame
with ``deploy``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from empose_core.models.features import input_size
from empose_core.models.lgd import LGDConfig, LGDModel
from empose_core.rotations import rot6d_to_matrix

NUM_JOINTS = 22


@dataclass
class JointMapperConfig:
    num_sensors: int = 12
    use_positions: bool = True
    use_orientations: bool = True
    use_mask: bool = True
    hidden: int = 512               # LSTM size per direction
    num_layers: int = 2
    bidirectional: bool = False     # True: the offline BiRNN of the supplement
    input_dropout: float = 0.0
    window: int = 0                 # bidirectional: run in overlapping windows of this many frames (0: whole)

    @property
    def input_dim(self) -> int:
        return input_size(self.num_sensors, self.use_positions, self.use_orientations, self.use_mask)


class JointMapper(nn.Module):
    """Sensor features ``x`` ``(N, T, D)`` -> joints ``(N, T, 22, 3)`` m and orientations ``(N, T, 22, 3, 3)``.

    Orientations are predicted as 6D (two columns) and orthonormalised (Gram-Schmidt), so they are
    always proper rotations.
    """

    def __init__(self, cfg: JointMapperConfig):
        super().__init__()
        self.cfg = cfg
        self.input_dropout = nn.Dropout(cfg.input_dropout) if cfg.input_dropout > 0 else nn.Identity()
        self.rnn = nn.LSTM(cfg.input_dim, cfg.hidden, cfg.num_layers, batch_first=True,
                           bidirectional=cfg.bidirectional)
        feat = cfg.hidden * (2 if cfg.bidirectional else 1)
        self.joints = nn.Linear(feat, NUM_JOINTS * 3)
        self.orientations = nn.Linear(feat, NUM_JOINTS * 6)
        with torch.no_grad():  # start at identity orientations: 6D bias = (e_x, e_y)
            self.orientations.bias.copy_(torch.tensor([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]).repeat(NUM_JOINTS))

    def heads(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """LSTM features ``(..., F)`` -> joints ``(..., 22, 3)``, orientations ``(..., 22, 3, 3)``."""
        j = self.joints(h).unflatten(-1, (NUM_JOINTS, 3))
        r = rot6d_to_matrix(self.orientations(h).unflatten(-1, (NUM_JOINTS, 6)))
        return j, r

    def forward(self, x: torch.Tensor, state=None, frame_mask=None) -> dict:
        if self.cfg.bidirectional and self.cfg.window and x.shape[1] > self.cfg.window:
            h, state = self._windowed(self.input_dropout(x)), None
        else:
            h, state = self.rnn(self.input_dropout(x), state)
        j, r = self.heads(h)
        return {"joints": j, "joint_rotations": r, "state": state}

    def _windowed(self, x: torch.Tensor) -> torch.Tensor:
        """BiRNN features of a long ``(N, T, D)`` input from windows of ``cfg.window`` frames.

        A BiRNN trained on short windows drifts on sequences much longer than those (measured: the
        bones it predicts shrink with the sequence length), so long inputs run in windows of the
        training length with a hop of half a window, each frame taken from the window whose centre
        is nearest (every frame is at least a quarter window from its window's edges, except at the
        sequence ends).
        """
        t, w = x.shape[1], self.cfg.window
        starts = list(range(0, t - w + 1, max(w // 2, 1)))
        if starts[-1] + w < t:
            starts.append(t - w)
        centres = torch.tensor([s + w / 2 for s in starts])
        owner = (torch.arange(t)[:, None] + 0.5 - centres[None]).abs().argmin(1)
        h = x.new_empty(x.shape[0], t, 2 * self.cfg.hidden)
        for k, s in enumerate(starts):
            own = (owner[s:s + w] == k).nonzero()[:, 0]
            if own.numel():
                hk, _ = self.rnn(x[:, s:s + w])
                h[:, s + own] = hk[:, own]
        return h


def ik_lgd_config(hidden: int = 512, num_blocks: int = 2, num_iterations: int = 3, step_size: float = 0.1,
                  mlp_dropout: float = 0.0, batch_norm: bool = True, average_shape: bool = True,
                  use_gradient: bool = True, analytic_init: bool = False) -> LGDConfig:
    """The LGD configuration of the IK stage: 22 joint "sensors" (position + orientation), no mask
    input (the mapper always outputs all joints), per-frame MLP initial estimate (no RNN: the IK is
    stateless; temporal context lives in the mapper). ``analytic_init``: the initial pose is
    :func:`~empose_core.models.lgd.analytic_pose` of the input orientations plus the MLP's correction."""
    return LGDConfig(num_sensors=NUM_JOINTS, use_positions=True, use_orientations=True, use_mask=False,
                     use_rnn=False, hidden=hidden, num_blocks=num_blocks, num_iterations=num_iterations,
                     step_size=step_size, mlp_dropout=mlp_dropout, batch_norm=batch_norm,
                     average_shape=average_shape, use_gradient=use_gradient, analytic_init=analytic_init)


def rest_bone_basis(joint_template: torch.Tensor, joint_shapedirs: torch.Tensor
                    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The rest bones ``J_j - J_parent(j)`` (j = 1..21) of the 22 body joints, affine in beta: the parent
    of each ``(21,)`` (long), the bones at beta = 0 ``(63,)`` m and their derivative ``(63, K)`` m per
    unit. ``joint_template``: ``(J, 3)`` or ``(J * 3,)``; ``joint_shapedirs``: ``(K, J, 3)`` or ``(K, J * 3)``."""
    from empose_core.bodymodel.skeleton import SMPL_BODY_PARENTS

    parent = torch.tensor([SMPL_BODY_PARENTS[j] for j in range(1, NUM_JOINTS)], dtype=torch.long,
                          device=joint_template.device)
    t0 = joint_template.reshape(-1, 3)[:NUM_JOINTS]
    sd = joint_shapedirs.reshape(joint_shapedirs.shape[0], -1, 3)[:, :NUM_JOINTS]
    x0 = (t0[1:] - t0[parent]).reshape(-1)
    dirs = (sd[:, 1:] - sd[:, parent]).permute(1, 2, 0).reshape(3 * (NUM_JOINTS - 1), -1)
    return parent, x0, dirs


class JointRenderer:
    """``render(theta (B, 66), beta (B, 10)) -> (joints (B, 22, 3), orientations (B, 22, 3, 3), joints)``:
    the IK's renderer (forward kinematics with trans = 0, no mesh), in the :class:`LGDModel`
    renderer signature (the third output is the joints again)."""

    def __init__(self, body_model, full_mesh: bool = False):
        self.body_model = body_model
        self.full_mesh = full_mesh  # the reference way (benchmarks): a full mesh forward for the joints

    def bone_basis(self, theta: torch.Tensor, joints: torch.Tensor
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The least-squares terms of the shape from the 21 bones of ``joints (B, 22, 3)`` in pose
        ``theta (B, 66)``: each bone ``J_j - J_parent(j) = G_parent(j) (R_j - R_parent(j))(beta)`` with
        ``G`` the global joint rotations and ``R(beta)`` the rest joints, affine in beta. Returns the rest
        bones at beta = 0 ``(B, 63)``, their derivative with respect to beta ``(B, 63, 10)`` and the
        joints' bones turned into their parents' rest frames ``G_parent^T (J_j - J_parent)`` ``(B, 63)``
        (metres)."""
        bm = self.body_model
        b = theta.shape[0]
        parent, x0, dirs = rest_bone_basis(bm.joint_template, bm.joint_shapedirs)
        g = bm.forward_joints(theta.reshape(b, NUM_JOINTS, 3),
                              torch.zeros(b, bm.num_betas, dtype=theta.dtype, device=theta.device)).joint_rotations
        j = joints.reshape(b, NUM_JOINTS, 3)
        target = (g[:, parent].transpose(-1, -2) @ (j[:, 1:] - j[:, parent])[..., None])[..., 0]
        return x0.expand(b, -1), dirs.expand(b, -1, -1), target.reshape(b, -1)

    def __call__(self, theta: torch.Tensor, beta: torch.Tensor):
        bm = self.body_model
        out = (bm if self.full_mesh else bm.forward_joints)(theta.reshape(-1, NUM_JOINTS, 3), beta)
        j = out.joints[:, :NUM_JOINTS]
        return j, out.joint_rotations[:, :NUM_JOINTS], j


class TwoStageNet(nn.Module):
    """The combined network: ``mapper`` (:class:`JointMapper`) then ``ik`` (:class:`LGDModel` on joints)."""

    def __init__(self, mapper_cfg: JointMapperConfig, ik_cfg: LGDConfig):
        super().__init__()
        self.mapper = JointMapper(mapper_cfg)
        self.ik = LGDModel(ik_cfg)


def joint_inputs_features(joints: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
    """IK input vector of joints ``(..., 22, 3)`` and orientations ``(..., 22, 3, 3)``: ``(..., 264)``
    (positions block, then the rotations flattened row-major, as the sensor features)."""
    return torch.cat([joints.flatten(-2), rotations.flatten(-3)], dim=-1)


def perturb_joints(joints: torch.Tensor, rotations: torch.Tensor, sigma_m: float, sigma_rad: float,
                   generator: torch.Generator | None = None) -> tuple[torch.Tensor, torch.Tensor]:
    """IK training augmentation: joints + N(0, sigma_m^2) per coordinate; orientations times a random
    rotation exp(w^), w ~ N(0, sigma_rad^2 I) (right-multiplied: a perturbation in the joint's frame).
    Shapes ``(..., 22, 3)`` / ``(..., 22, 3, 3)``; returns new tensors."""
    from empose_core.rotations import axis_angle_to_matrix

    if sigma_m > 0:
        joints = joints + sigma_m * torch.randn(joints.shape, generator=generator, dtype=joints.dtype)
    if sigma_rad > 0:
        w = sigma_rad * torch.randn(rotations.shape[:-1], generator=generator, dtype=rotations.dtype)
        rotations = rotations @ axis_angle_to_matrix(w)
    return joints, rotations


def mapper_loss_terms(joints: torch.Tensor, rotations: torch.Tensor, target_joints: torch.Tensor,
                      target_rotations: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-frame joint-mapper errors ``(N, T)``: sum over the 22 joints of the Euclidean distance (m),
    and sum over the 22 joints of the Frobenius norm of the orientation difference."""
    d = ((joints - target_joints) ** 2).sum(-1).add(1e-12).sqrt().sum(-1)
    r = ((rotations - target_rotations) ** 2).sum((-1, -2)).add(1e-12).sqrt().sum(-1)
    return d, r


def combine_two_stage(mapper_ckpt, ik_ckpt, device="cpu"):
    """A ``two_stage`` :class:`~empose_core.models.estimator.Estimator` from a trained joint mapper
    and a trained IK checkpoint (directories or shipped names), plus a ``training`` summary of both.

    Raises:
        ModelFileError / InputError: a checkpoint of the wrong kind, different normalisations, or
            an IK whose sensor set differs from the mapper's.
    """
    from empose_core.config import to_dict
    from empose_core.errors import InputError
    from empose_core.models.checkpoint import load_checkpoint
    from empose_core.models.config import ModelConfig
    from empose_core.models.estimator import build_estimator

    mapper, m_info = load_checkpoint(mapper_ckpt, device=device)
    ik, i_info = load_checkpoint(ik_ckpt, device=device)
    if mapper.cfg.kind != "joint_mapper":
        raise InputError(f"--mapper {mapper_ckpt}: a {mapper.cfg.kind} checkpoint, not a joint_mapper")
    if ik.cfg.kind != "lgd_ik":
        raise InputError(f"--ik {ik_ckpt}: a {ik.cfg.kind} checkpoint, not an lgd_ik")
    if mapper.cfg.normalisation != ik.cfg.normalisation:
        raise InputError(f"the mapper uses {mapper.cfg.normalisation!r} normalisation and the IK "
                         f"{ik.cfg.normalisation!r}; both stages must use the same")
    m_cfg, i_cfg = to_dict(mapper.cfg), to_dict(ik.cfg)
    if mapper.cfg.is_offline_only and not m_cfg.get("mapper_window"):
        # a BiRNN mapper runs in windows of the length it was trained on (JointMapper._windowed)
        m_cfg["mapper_window"] = int((m_info.get("data") or {}).get("window") or 0)
    i_cfg["sensors"] = mapper.cfg.sensors  # the IK's input is always the 22 joints
    cfg = ModelConfig(kind="two_stage", sensors=mapper.cfg.sensors, normalisation=mapper.cfg.normalisation,
                      use_positions=mapper.cfg.use_positions, use_orientations=mapper.cfg.use_orientations,
                      use_mask=mapper.cfg.use_mask, body_model=mapper.cfg.body_model,
                      stages={"mapper": m_cfg, "ik": i_cfg})
    est = build_estimator(cfg, device=device, body_model=mapper.body_model)
    est.net.mapper.load_state_dict(mapper.net.state_dict(), strict=True)
    est.net.ik.load_state_dict(ik.net.state_dict(), strict=True)
    est.eval()
    training = {"mapper": {"path": m_info["path"], **(m_info.get("training") or {})},
                "ik": {"path": i_info["path"], **(i_info.get("training") or {})}}
    return est, training
