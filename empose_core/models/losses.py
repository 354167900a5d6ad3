"""Training losses of the LGD models (reference-spec 5.2) and of the baselines (reference-spec 5.3).

All terms are computed explicitly (no gradient leaks out of the model's forward pass). Every
per-frame term is averaged over the valid frames of each sequence (``frame_valid``; padding and
frames without a normalisation reference are excluded), then over the sequences of the batch,
like the reference's ``padded_loss`` (mean over the batch of sum_t valid * l_t / seq_len). The
batch mean is linear in the sequences, so DistributedDataParallel's gradient averaging over
equal per-rank batches equals the gradient of one process holding the global batch.

LGD (history h = 0..N of the N+1 estimates):

* ``L_pose(h)``: L1 on the 66 axis-angle numbers (mean over the 66), incl. the normalised root;
* ``L_shape(h)``: L1 on the 10 betas (mean over the 10), target broadcast over frames;
* ``L_fk``: sum over the 22 joints of the Euclidean joint distance (m), on the final estimate;
* ``L_rec(h)``: sum over valid active sensors of ||p - p^||_2 (m) + ||R - R^||_F against the
  (noisy) network inputs;
* total = [l1 sum_h L_pose(h) + l2 sum_h L_shape(h) + l4 sum_h L_rec(h)] / (N+1) + l3 L_fk.
  The reference adds ``l3 L_fk(final)`` once per h inside the bracket, which after the division is
  exactly ``l3 L_fk(final)``; that value is what is computed here (decision: same number as the
  reference, without the repetition).
* ``faithful_leaked_recon``: + sum_{i<N} L_rec(i) with weight 1 and no division, the term the
  reference's ``.backward()`` inside its forward pass silently added to the weight gradients.

Baselines (reference ``FeedForwardResNet`` / ``SimpleRNN`` losses):

* total = l1 (L_pose_body + L_pose_root) + l2 L_shape + l3 L_fk, with L_pose_body = sum over the
  21 body joints of the squared L2 axis-angle difference, L_pose_root the same for the root,
  L_shape the L1 mean over the betas, L_fk as above. The reference ignores l1, l2 for the
  baselines (fixed at 1, as in supplement Tab. 6); the baseline configs set them to 1.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from empose_core.errors import InputError
from empose_core.models.lgd import reconstruction_loss


@dataclass
class LossConfig:
    """Loss weights (YAML section ``loss:``). Defaults: LGD RNN 6, supplement Tab. 5."""

    pose_weight: float = 10.0     # lambda_1
    shape_weight: float = 1.0     # lambda_2
    fk_weight: float = 0.1        # lambda_3
    recon_weight: float = 0.01    # lambda_4 (LGD only)

    def __post_init__(self) -> None:
        for key in ("pose_weight", "shape_weight", "fk_weight", "recon_weight"):
            if getattr(self, key) < 0:
                raise InputError(f"loss.{key} must be >= 0, got {getattr(self, key)}")


def sequence_mean(per_frame: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """Mean over the batch of per-sequence means over valid frames.

    ``per_frame`` ``(N, T)``, ``valid`` ``(N, T)`` bool -> scalar. A sequence without valid frames
    contributes 0 (and still counts in the batch mean, as in the reference).
    """
    w = valid.to(per_frame.dtype)
    per_seq = (per_frame * w).sum(1) / w.sum(1).clamp_min(1.0)
    return per_seq.mean()


def pose_l1(theta: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(N, T, 66)`` x2 -> ``(N, T)``: mean absolute axis-angle difference (rad)."""
    return (theta - target).abs().mean(-1)


def shape_l1(beta: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``beta`` ``(N, T, 10)``, ``target`` ``(N, 10)`` or ``(N, T, 10)`` -> ``(N, T)`` mean |difference|."""
    if target.dim() == 2:
        target = target[:, None]
    return (beta - target).abs().mean(-1)


def joint_distance_sum(joints: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """``(N, T, J, 3)`` x2 -> ``(N, T)``: sum over joints of the Euclidean distance (m)."""
    return ((joints - target) ** 2).sum(-1).add(1e-12).sqrt().sum(-1)


def _targets(batch: dict[str, torch.Tensor], n: int, t: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    for key in ("pose", "betas", "joints"):
        if key not in batch:
            raise InputError(f"batch: missing target key {key!r} needed by the loss")
    pose, betas, joints = batch["pose"], batch["betas"], batch["joints"]
    if pose.shape != (n, t, 66) or betas.shape[0] != n or joints.shape[:2] != (n, t):
        raise InputError(f"batch targets: pose {tuple(pose.shape)}, betas {tuple(betas.shape)}, joints "
                         f"{tuple(joints.shape)} do not match the inputs ({n} windows of {t} frames)")
    return pose, betas, joints[:, :, :22]


def lgd_loss(out: dict[str, Any], batch: dict[str, torch.Tensor], cfg: LossConfig, leaked_recon: bool = False,
             use_positions: bool = True, use_orientations: bool = True) -> dict[str, torch.Tensor]:
    """The LGD training loss (module docstring) of an :class:`Estimator` output ``out``.

    Returns a dict with ``total`` (differentiable) and the detached components ``pose``, ``shape``,
    ``recon`` (sums over h divided by N+1, before weighting), ``fk`` (final) and ``leaked_recon``.
    """
    inp, hist = out["inputs"], out["history"]
    n, t = inp["x"].shape[:2]
    pose_t, betas_t, joints_t = _targets(batch, n, t)
    valid = inp["frame_valid"]
    rows = n * t
    terms_pose, terms_shape, terms_rec = [], [], []
    for h in hist:
        terms_pose.append(sequence_mean(pose_l1(h["theta"], pose_t), valid))
        terms_shape.append(sequence_mean(shape_l1(h["beta"], betas_t), valid))
        rec = reconstruction_loss(inp["positions"].reshape(rows, *inp["positions"].shape[2:]),
                                  inp["rotations"].reshape(rows, *inp["rotations"].shape[2:]),
                                  h["positions"].reshape(rows, *h["positions"].shape[2:]),
                                  h["rotations"].reshape(rows, *h["rotations"].shape[2:]),
                                  inp["mask"].reshape(rows, -1), use_positions, use_orientations)
        terms_rec.append(sequence_mean(rec.reshape(n, t), valid))
    k = len(hist)
    fk = sequence_mean(joint_distance_sum(hist[-1]["joints"], joints_t), valid)
    pose, shape, recon = sum(terms_pose) / k, sum(terms_shape) / k, sum(terms_rec) / k
    total = cfg.pose_weight * pose + cfg.shape_weight * shape + cfg.recon_weight * recon + cfg.fk_weight * fk
    leaked = sum(terms_rec[:-1]) if k > 1 else torch.zeros((), dtype=total.dtype, device=total.device)
    if leaked_recon:
        total = total + leaked
    return {"total": total, "pose": pose.detach(), "shape": shape.detach(), "recon": recon.detach(),
            "fk": fk.detach(), "leaked_recon": torch.as_tensor(leaked).detach()}


def baseline_loss(out: dict[str, Any], batch: dict[str, torch.Tensor], cfg: LossConfig) -> dict[str, torch.Tensor]:
    """The baselines' training loss (module docstring).

    Returns ``total`` and the detached components ``pose`` (body + root, unweighted), ``pose_root``,
    ``shape`` and ``fk``.
    """
    inp = out["inputs"]
    n, t = inp["x"].shape[:2]
    pose_t, betas_t, joints_t = _targets(batch, n, t)
    valid = inp["frame_valid"]
    d2 = (out["theta"] - pose_t) ** 2
    body = sequence_mean(d2[..., 3:].sum(-1), valid)
    root = sequence_mean(d2[..., :3].sum(-1), valid)
    shape = sequence_mean(shape_l1(out["beta"], betas_t), valid)
    fk = sequence_mean(joint_distance_sum(out["joints"], joints_t), valid)
    total = cfg.pose_weight * (body + root) + cfg.shape_weight * shape + cfg.fk_weight * fk
    return {"total": total, "pose": (body + root).detach(), "pose_root": root.detach(), "shape": shape.detach(),
            "fk": fk.detach()}


def mapper_loss(out: dict[str, Any], batch: dict[str, torch.Tensor], cfg: LossConfig) -> dict[str, torch.Tensor]:
    """The joint mapper's loss (two-stage denoiser, supplement section 9: direct supervision with the
    ground-truth joints and orientations):

    total = l3 L_joints + l1 L_ori, with L_joints the sum over the 22 joints of the Euclidean joint
    distance (m) and L_ori the sum over the 22 joints of ||R - R_gt||_F (global orientations in the
    normalised frame). ``pose_weight`` (l1) weighs the orientations, ``fk_weight`` (l3) the joints.
    """
    from empose_core.models.two_stage import mapper_loss_terms

    inp = out["inputs"]
    n, t = inp["x"].shape[:2]
    for key in ("joints", "joint_rotations"):
        if key not in batch:
            raise InputError(f"batch: missing target key {key!r} needed by the joint-mapper loss")
    tj, tr = batch["joints"][:, :, :22], batch["joint_rotations"][:, :, :22]
    if tj.shape[:2] != (n, t) or tr.shape[:2] != (n, t):
        raise InputError(f"batch targets: joints {tuple(tj.shape)}, joint_rotations {tuple(tr.shape)} do not match "
                         f"the inputs ({n} windows of {t} frames)")
    d, r = mapper_loss_terms(out["joints"], out["joint_rotations"], tj, tr)
    valid = inp["frame_valid"]
    fk, ori = sequence_mean(d, valid), sequence_mean(r, valid)
    total = cfg.fk_weight * fk + cfg.pose_weight * ori
    return {"total": total, "fk": fk.detach(), "orientation": ori.detach()}


def estimator_loss(estimator, out: dict[str, Any], batch: dict[str, torch.Tensor],
                   cfg: LossConfig) -> dict[str, torch.Tensor]:
    """The training loss of ``estimator``'s kind for its output ``out`` on ``batch``: LGD (also the
    two-stage IK, whose "sensors" are the 22 joints), baseline, or joint mapper. A combined
    ``two_stage`` model is not trained as a whole (its stages train independently)."""
    mc = estimator.cfg
    if mc.is_lgd:
        return lgd_loss(out, batch, cfg, mc.faithful_leaked_recon, mc.use_positions, mc.use_orientations)
    if mc.kind == "lgd_ik":
        return lgd_loss(out, batch, cfg)
    if mc.kind == "joint_mapper":
        return mapper_loss(out, batch, cfg)
    if mc.kind == "two_stage":
        raise InputError("a two_stage model is not trained as a whole: train its stages (configs "
                         "two_stage_12_mapper and two_stage_12_ik) and combine them with empose model combine")
    return baseline_loss(out, batch, cfg)


#: MPJPE joints: the 22 body joints except the two feet (10, 11), as the reference's metrics.
MPJPE_JOINTS: tuple[int, ...] = tuple(j for j in range(22) if j not in (10, 11))


def mpjpe_sums(joints: torch.Tensor, target: torch.Tensor, valid: torch.Tensor) -> tuple[float, int]:
    """(sum of per-frame mean joint errors over valid frames in metres, number of valid frames) on the
    20 MPJPE joints, for pooling over several batches (validation)."""
    idx = torch.tensor(MPJPE_JOINTS, device=joints.device)
    e = (joints.index_select(2, idx) - target[:, :, :22].index_select(2, idx)).norm(dim=-1).mean(-1)
    v = valid.to(e.dtype)
    return float((e * v).sum()), int(v.sum())
