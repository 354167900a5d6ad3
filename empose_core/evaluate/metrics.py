"""Pose metrics of the EM-POSE protocol (MPJPE, PA-MPJPE, MPJAE), jitter and frame splits.

Definitions (reference-spec §7.1; docs/metrics.md has the full text):

* **MPJPE** (mm): Euclidean joint-position error per (frame, joint) over ``MPJPE_JOINTS`` (the 22
  SMPL body joints without the two feet; the root is included). Joints come from body-model FK with
  the *predicted* root orientation, each side with its own shape, and translation 0, so the pelvis
  error is only ``|J0(beta) - J0(beta_hat)|``.
* **PA-MPJPE** (mm): per frame, a similarity transform (rotation, translation, optimal scale, no
  reflection) fitted on ``PA_FIT_JOINTS`` (all 22) maps the prediction onto the GT; the error is
  then taken over ``MPJPE_JOINTS``.
* **MPJAE** (deg): geodesic angle between predicted and GT *global* (chain-accumulated) joint
  orientations computed with the root set to identity, over ``MPJAE_JOINTS`` (15 joints). Root
  orientation errors do not enter.
* **Jitter** (m/s^3): ``|p[t+3] - 3 p[t+2] + 3 p[t+1] - p[t]| * fps^3`` per joint. Peers print it
  divided by 100 (TransPose) or 1000 (PIP/PNP, "km/s^3"); we keep m/s^3 and always report the GT
  jitter next to it.
* **Aggregation** (:func:`summarise`): mean and std (ddof 0) pooled over all (frame, joint) entries;
  across sequences the per-frame entries are concatenated (frame-weighted "overall average").
* **Frame splits** (:func:`frame_split_mask`): ``'avail'`` (no sensor missing) is the paper's setting:
  the reference silently drops every frame in which any of the 12 sensors is missing, even for the
  6-sensor models.

Frames: SMPL y-up, body facing +z, +x = the subject's left. Positions in metres inside the
functions; :class:`PoseErrors` stores mm and degrees as its field names say.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Sequence

import numpy as np
import torch

from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES
from empose_core.errors import InputError
from empose_core.geometry import procrustes_align
from empose_core.rotations import axis_angle_to_matrix, geodesic_angle

if TYPE_CHECKING:  # pragma: no cover
    from empose_core.bodymodel import BodyModel

__all__ = [
    "BODY_JOINT_NAMES", "NUM_BODY_JOINTS", "MPJPE_JOINTS", "PA_FIT_JOINTS", "MPJAE_JOINTS",
    "JITTER_JOINTS", "MPJPE_JOINT_NAMES", "PA_FIT_JOINT_NAMES", "MPJAE_JOINT_NAMES", "SPLITS",
    "joint_position_errors", "pa_joint_position_errors", "global_orientations",
    "joint_angle_errors", "jitter", "jitter_window_mask", "frame_split_mask", "summarise",
    "PoseErrors", "pose_metrics", "concatenate_errors",
]

# The 22 SMPL body joints (root + 21), indices 0..21, in SMPL/SMPL-H order; the metric joint sets
# below are defined by these names.
BODY_JOINT_NAMES: tuple[str, ...] = tuple(SMPL_BODY_JOINT_NAMES[:22])
NUM_BODY_JOINTS = 22


def _ids(names: Sequence[str]) -> tuple[int, ...]:
    return tuple(BODY_JOINT_NAMES.index(n) for n in names)


#: MPJPE evaluation joints (20): all 22 body joints except left_foot (10) and right_foot (11).
MPJPE_JOINT_NAMES: tuple[str, ...] = tuple(n for n in BODY_JOINT_NAMES
                                           if n not in ("left_foot", "right_foot"))
MPJPE_JOINTS: tuple[int, ...] = _ids(MPJPE_JOINT_NAMES)
#: Joints the per-frame Procrustes alignment of PA-MPJPE is fitted on (all 22).
PA_FIT_JOINT_NAMES: tuple[str, ...] = BODY_JOINT_NAMES
PA_FIT_JOINTS: tuple[int, ...] = _ids(PA_FIT_JOINT_NAMES)
#: MPJAE evaluation joints (15): no root, ankles, feet or wrists.
MPJAE_JOINT_NAMES: tuple[str, ...] = (
    "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "spine3", "neck",
    "left_collar", "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow",
    "right_elbow",
)
MPJAE_JOINTS: tuple[int, ...] = _ids(MPJAE_JOINT_NAMES)
#: Joints jitter is averaged over in :func:`pose_metrics` (all 22 body joints; our choice, the
#: reference has no jitter metric).
JITTER_JOINTS: tuple[int, ...] = PA_FIT_JOINTS

SPLITS: tuple[str, ...] = ("all", "avail", "miss")

_MM = 1000.0
_DEG = 180.0 / math.pi


# --------------------------------------------------------------------------------------------
# validation helpers
# --------------------------------------------------------------------------------------------

def _as_tensor(x, name: str, dtype: torch.dtype | None = None) -> torch.Tensor:
    if isinstance(x, torch.Tensor):
        t = x
    else:
        try:
            t = torch.as_tensor(np.asarray(x))
        except (TypeError, ValueError) as exc:
            raise InputError(f"{name}: cannot be converted to a tensor ({exc})") from None
    if dtype is not None:
        t = t.to(dtype)
    return t


def _check_finite(t: torch.Tensor, name: str) -> None:
    if t.is_floating_point() and not bool(torch.isfinite(t).all()):
        n = int((~torch.isfinite(t)).sum())
        raise InputError(f"{name}: contains {n} NaN or inf values")


def _check_points(t: torch.Tensor, name: str) -> None:
    if t.dim() < 2 or t.shape[-1] != 3:
        raise InputError(f"{name}: expected shape (..., J, 3), got {tuple(t.shape)}")
    if not t.is_floating_point():
        raise InputError(f"{name}: expected a floating-point tensor, got {t.dtype}")
    _check_finite(t, name)


def _check_same_shape(a: torch.Tensor, b: torch.Tensor, na: str, nb: str) -> None:
    if a.shape != b.shape:
        raise InputError(f"{na} has shape {tuple(a.shape)} but {nb} has shape {tuple(b.shape)}")


def _joint_index(joints: Sequence[int], num_joints: int, name: str,
                 device: torch.device) -> torch.Tensor:
    idx = [int(j) for j in joints]
    if not idx:
        raise InputError(f"{name}: empty joint set")
    bad = [j for j in idx if not 0 <= j < num_joints]
    if bad:
        raise InputError(f"{name}: joint indices {bad} out of range for {num_joints} joints")
    return torch.tensor(idx, dtype=torch.long, device=device)


def _parents_list(parents, num_joints: int) -> list[int]:
    p = [int(v) for v in (parents.tolist() if isinstance(parents, (torch.Tensor, np.ndarray))
                          else parents)]
    if len(p) < num_joints:
        raise InputError(f"parents: {len(p)} entries for {num_joints} joints")
    p = p[:num_joints]
    if p[0] != -1:
        raise InputError(f"parents: joint 0 must be the root (parent -1), got {p[0]}")
    for j in range(1, num_joints):
        if not 0 <= p[j] < j:
            raise InputError(f"parents: joint {j} has parent {p[j]}; parents must precede children")
    return p


# --------------------------------------------------------------------------------------------
# per-(frame, joint) errors
# --------------------------------------------------------------------------------------------

def joint_position_errors(pred: torch.Tensor, gt: torch.Tensor,
                          joints: Sequence[int] = MPJPE_JOINTS) -> torch.Tensor:
    """Euclidean joint-position error per frame and joint.

    Args:
        pred: ``(..., F, J, 3)`` predicted joint positions (metres, any common frame with ``gt``).
        gt: ``(..., F, J, 3)`` ground-truth joint positions, same shape.
        joints: indices into the J axis to evaluate (default ``MPJPE_JOINTS``).

    Returns:
        ``(..., F, len(joints))`` distances in the unit of the inputs (metres). No alignment.
    """
    _check_points(pred, "pred")
    _check_points(gt, "gt")
    _check_same_shape(pred, gt, "pred", "gt")
    idx = _joint_index(joints, pred.shape[-2], "joints", pred.device)
    return torch.linalg.vector_norm(pred.index_select(-2, idx) - gt.index_select(-2, idx), dim=-1)


def pa_joint_position_errors(pred: torch.Tensor, gt: torch.Tensor,
                             fit_joints: Sequence[int] = PA_FIT_JOINTS,
                             eval_joints: Sequence[int] = MPJPE_JOINTS,
                             scale: bool = True) -> torch.Tensor:
    """Procrustes-aligned joint-position error per frame and joint (PA-MPJPE entries).

    For every frame independently, the similarity transform ``x -> s R x + t`` (rotation without
    reflection, optimal scale ``s`` when ``scale``) minimising ``sum_j |s R pred_j + t - gt_j|^2``
    over ``fit_joints`` is applied to *all* predicted joints (the prediction is aligned to the GT);
    the error is then taken over ``eval_joints``.

    Args:
        pred: ``(..., F, J, 3)`` predicted joints (metres).
        gt: ``(..., F, J, 3)`` ground-truth joints (metres).
        fit_joints: joints the alignment is fitted on (default all 22, ``PA_FIT_JOINTS``).
        eval_joints: joints the error is taken over (default ``MPJPE_JOINTS``).
        scale: fit the optimal scale (the reference does).

    Returns:
        ``(..., F, len(eval_joints))`` distances in metres.
    """
    _check_points(pred, "pred")
    _check_points(gt, "gt")
    _check_same_shape(pred, gt, "pred", "gt")
    fit = _joint_index(fit_joints, pred.shape[-2], "fit_joints", pred.device)
    ev = _joint_index(eval_joints, pred.shape[-2], "eval_joints", pred.device)
    fit = torch.unique(fit)
    if fit.numel() < 3:
        raise InputError(f"fit_joints: a similarity fit needs at least 3 joints, got {fit.numel()}")
    # 0/1 point weights fit on fit_joints only but map every joint with the same transform
    w = torch.zeros(pred.shape[-2], dtype=pred.dtype, device=pred.device)
    w[fit] = 1.0
    aligned = procrustes_align(pred, gt, scale=scale, weights=w.expand(pred.shape[:-1]))
    return torch.linalg.vector_norm(aligned.index_select(-2, ev) - gt.index_select(-2, ev), dim=-1)


def _as_rotmats(rot: torch.Tensor, name: str) -> torch.Tensor:
    if rot.dim() >= 2 and rot.shape[-1] == 3 and (rot.dim() < 3 or rot.shape[-2:] != (3, 3)):
        _check_finite(rot, name)
        return axis_angle_to_matrix(rot)
    if rot.dim() >= 3 and rot.shape[-2:] == (3, 3):
        _check_finite(rot, name)
        return rot
    raise InputError(f"{name}: expected (..., J, 3) axis-angle or (..., J, 3, 3) rotation matrices, "
                     f"got {tuple(rot.shape)}")


def global_orientations(local_rot: torch.Tensor, parents: Sequence[int] | torch.Tensor,
                        root_identity: bool = True) -> torch.Tensor:
    """Chain-accumulated ("global") joint orientations ``G_j = G_parent(j) @ R_j``.

    Args:
        local_rot: ``(..., J, 3, 3)`` local (parent-relative) rotation matrices, or ``(..., J, 3)``
            axis-angle (radians). ``(..., 3, 3)`` input is always read as matrices (so J = 3
            axis-angle must be given as matrices).
        parents: J parent indices (or more; the first J are used), root = -1, every parent index
            smaller than its child's.
        root_identity: replace the root rotation by the identity (the MPJAE convention, which makes
            the metric independent of the root orientation).

    Returns:
        ``(..., J, 3, 3)`` orientations in the root frame (``root_identity``) or the world frame.
    """
    R = _as_rotmats(local_rot, "local_rot")
    J = R.shape[-3]
    par = _parents_list(parents, J)
    out: list[torch.Tensor] = []
    for j in range(J):
        if j == 0:
            out.append(torch.eye(3, dtype=R.dtype, device=R.device).expand_as(R[..., 0, :, :])
                       if root_identity else R[..., 0, :, :])
        else:
            out.append(out[par[j]] @ R[..., j, :, :])
    return torch.stack(out, dim=-3)


def joint_angle_errors(pred_local: torch.Tensor, gt_local: torch.Tensor,
                       parents: Sequence[int] | torch.Tensor,
                       joints: Sequence[int] = MPJAE_JOINTS) -> torch.Tensor:
    """Geodesic angle between predicted and GT global orientations (root = identity), per joint.

    Args:
        pred_local: ``(..., F, J, 3, 3)`` local rotation matrices or ``(..., F, J, 3)`` axis-angle.
        gt_local: same shape as ``pred_local``.
        parents: kinematic tree, see :func:`global_orientations`.
        joints: joints to evaluate (default ``MPJAE_JOINTS``).

    Returns:
        ``(..., F, len(joints))`` angles in radians, in [0, pi].
    """
    pred_local = _as_tensor(pred_local, "pred_local")
    gt_local = _as_tensor(gt_local, "gt_local")
    _check_same_shape(pred_local, gt_local, "pred_local", "gt_local")
    Gp = global_orientations(pred_local, parents, root_identity=True)
    Gg = global_orientations(gt_local, parents, root_identity=True)
    idx = _joint_index(joints, Gp.shape[-3], "joints", Gp.device)
    return geodesic_angle(Gp.index_select(-3, idx), Gg.index_select(-3, idx))


def jitter(joints: torch.Tensor, fps: float) -> torch.Tensor:
    """Per-joint jitter: norm of the third finite difference times ``fps**3``.

    ``jitter[t, j] = |p[t+3, j] - 3 p[t+2, j] + 3 p[t+1, j] - p[t, j]| * fps**3``.

    Args:
        joints: ``(..., F, J, 3)`` joint positions in metres, frames equally spaced.
        fps: frame rate in Hz (> 0).

    Returns:
        ``(..., F - 3, J)`` in **m/s^3** (TransPose prints /100, PIP/PNP /1000). Empty along the
        time axis when F < 4.
    """
    _check_points(joints, "joints")
    if joints.dim() < 3:
        raise InputError(f"joints: expected shape (..., F, J, 3), got {tuple(joints.shape)}")
    if not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps: must be a positive number, got {fps!r}")
    p = joints
    d3 = p[..., 3:, :, :] - 3 * p[..., 2:-1, :, :] + 3 * p[..., 1:-2, :, :] - p[..., :-3, :, :]
    return torch.linalg.vector_norm(d3, dim=-1) * float(fps) ** 3


def jitter_window_mask(frame_mask: torch.Tensor) -> torch.Tensor:
    """Which jitter entries (third differences) lie entirely inside a frame mask.

    Args:
        frame_mask: ``(..., F)`` bool.

    Returns:
        ``(..., F - 3)`` bool; entry t is True iff frames t, t+1, t+2, t+3 are all True.
    """
    m = frame_mask
    if m.shape[-1] < 4:
        return m[..., :0]
    return m[..., :-3] & m[..., 1:-2] & m[..., 2:-1] & m[..., 3:]


def frame_split_mask(sensor_mask: torch.Tensor, split: str) -> torch.Tensor:
    """Frames belonging to an evaluation split.

    Args:
        sensor_mask: ``(..., F, S)`` bool, True = sensor S delivered a valid reading in that frame
            (0/1 integers are accepted). To reproduce the paper pass the mask of all 12 sensors,
            also for 6-sensor models.
        split: ``'all'`` every frame; ``'avail'`` frames with no sensor missing (the paper's
            setting: the reference silently drops all other frames); ``'miss'`` frames with at
            least one sensor missing. ``avail`` and ``miss`` partition ``all``.

    Returns:
        ``(..., F)`` bool.
    """
    m = _as_tensor(sensor_mask, "sensor_mask")
    if m.dim() < 2:
        raise InputError(f"sensor_mask: expected shape (..., F, S), got {tuple(m.shape)}")
    if m.dtype != torch.bool:
        if m.is_floating_point() and not bool(torch.isfinite(m).all()):
            raise InputError("sensor_mask: contains NaN or inf")
        if not bool(((m == 0) | (m == 1)).all()):
            raise InputError(f"sensor_mask: expected bool (or 0/1) values, got {m.dtype} with other "
                             "values")
        m = m != 0
    if split == "all":
        return torch.ones(m.shape[:-1], dtype=torch.bool, device=m.device)
    if split == "avail":
        return m.all(dim=-1)
    if split == "miss":
        return ~m.all(dim=-1)
    raise InputError(f"split: unknown split {split!r}, expected one of {list(SPLITS)}")


def summarise(errors) -> tuple[float, float]:
    """Pooled mean and standard deviation (ddof 0) over all entries.

    Args:
        errors: an array/tensor of any shape (e.g. ``(F, J)`` per-frame, per-joint errors), or a
            sequence of such arrays (pooled by concatenating all their entries, so the result is
            frame-weighted across sequences).

    Returns:
        ``(mean, std)`` as floats; ``(nan, nan)`` when there are no entries.
    """
    if isinstance(errors, (list, tuple)):
        parts = [np.asarray(_to_numpy(e), dtype=np.float64).ravel() for e in errors]
        a = np.concatenate(parts) if parts else np.zeros(0)
    else:
        a = np.asarray(_to_numpy(errors), dtype=np.float64).ravel()
    if a.size == 0:
        return float("nan"), float("nan")
    if not np.isfinite(a).all():
        raise InputError(f"errors: contains {int((~np.isfinite(a)).sum())} NaN or inf values")
    return float(a.mean()), float(a.std())


def _to_numpy(x) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        return x.detach().cpu().to(torch.float64).numpy()
    return np.asarray(x)


# --------------------------------------------------------------------------------------------
# full protocol on SMPL(-H) parameters
# --------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class PoseErrors:
    """Per-(frame, joint) errors of one sequence (or of several, concatenated along frames).

    Attributes:
        mpjpe_mm: ``(N, 20)`` float64, MPJPE entries in mm over ``MPJPE_JOINTS``.
        pa_mpjpe_mm: ``(N, 20)`` float64, PA-MPJPE entries in mm over ``MPJPE_JOINTS``.
        mpjae_deg: ``(N, 15)`` float64, MPJAE entries in degrees over ``MPJAE_JOINTS``.
        jitter: ``(M, 22)`` float64 predicted jitter in m/s^3 over ``JITTER_JOINTS``, or None when no
            fps was given. Only third differences whose 4 frames all lie in the frame mask count.
        gt_jitter: ``(M, 22)`` the same for the ground truth, or None.
        frame_indices: ``(N,)`` int64, the evaluated frames' indices in their sequence.
        total_frames: number of frames before masking (summed when concatenated).
        fps: frame rate used for jitter, or None.
    """

    mpjpe_mm: np.ndarray
    pa_mpjpe_mm: np.ndarray
    mpjae_deg: np.ndarray
    jitter: np.ndarray | None
    gt_jitter: np.ndarray | None
    frame_indices: np.ndarray
    total_frames: int
    fps: float | None = None

    @property
    def frames(self) -> int:
        """Number of evaluated frames N."""
        return int(self.mpjpe_mm.shape[0])

    def summary(self) -> dict[str, tuple[float, float] | int | None]:
        """``{'mpjpe_mm': (mean, std), 'pa_mpjpe_mm': ..., 'mpjae_deg': ..., 'jitter': ... | None,
        'gt_jitter': ... | None, 'frames': N}`` via :func:`summarise`."""
        return {
            "mpjpe_mm": summarise(self.mpjpe_mm),
            "pa_mpjpe_mm": summarise(self.pa_mpjpe_mm),
            "mpjae_deg": summarise(self.mpjae_deg),
            "jitter": None if self.jitter is None else summarise(self.jitter),
            "gt_jitter": None if self.gt_jitter is None else summarise(self.gt_jitter),
            "frames": self.frames,
        }


def concatenate_errors(errors: Sequence[PoseErrors]) -> PoseErrors:
    """Pool several sequences' errors by concatenating their frames (frame-weighted overall).

    Jitter is kept only if every part has it. ``frame_indices`` keep each part's own indices;
    ``fps`` is kept if all parts agree, else None.
    """
    errors = list(errors)
    if not errors:
        raise InputError("errors: nothing to concatenate")
    has_jit = all(e.jitter is not None for e in errors)
    fps_set = {e.fps for e in errors}

    def cat(name: str, width: int) -> np.ndarray:
        return np.concatenate([getattr(e, name).reshape(-1, width) for e in errors], axis=0)

    return PoseErrors(
        mpjpe_mm=cat("mpjpe_mm", errors[0].mpjpe_mm.shape[1]),
        pa_mpjpe_mm=cat("pa_mpjpe_mm", errors[0].pa_mpjpe_mm.shape[1]),
        mpjae_deg=cat("mpjae_deg", errors[0].mpjae_deg.shape[1]),
        jitter=cat("jitter", errors[0].jitter.shape[1]) if has_jit else None,
        gt_jitter=cat("gt_jitter", errors[0].gt_jitter.shape[1]) if has_jit else None,
        frame_indices=np.concatenate([e.frame_indices for e in errors]),
        total_frames=sum(e.total_frames for e in errors),
        fps=fps_set.pop() if len(fps_set) == 1 else None,
    )


def _pose_rotations(pose, name: str) -> torch.Tensor:
    """(F, 66) / (F, 22, 3) axis-angle or (F, 22, 3, 3) matrices -> (F, 22, 3, 3) float64."""
    p = _as_tensor(pose, name)
    if not p.is_floating_point():
        raise InputError(f"{name}: expected floating-point values, got {p.dtype}")
    _check_finite(p, name)
    p = p.detach().to(device="cpu", dtype=torch.float64)
    if p.dim() == 2 and p.shape[1] == 3 * NUM_BODY_JOINTS:
        p = p.reshape(p.shape[0], NUM_BODY_JOINTS, 3)
    if p.dim() == 3 and p.shape[1:] == (NUM_BODY_JOINTS, 3):
        return axis_angle_to_matrix(p)
    if p.dim() == 4 and p.shape[1:] == (NUM_BODY_JOINTS, 3, 3):
        return p
    raise InputError(f"{name}: expected shape (F, 66) or (F, 22, 3) axis-angle [root | 21 body "
                     f"joints] or (F, 22, 3, 3) rotation matrices, got {tuple(p.shape)}")


def _betas(betas, name: str, num_frames: int) -> torch.Tensor:
    b = _as_tensor(betas, name)
    if not b.is_floating_point():
        raise InputError(f"{name}: expected floating-point values, got {b.dtype}")
    _check_finite(b, name)
    if b.dim() == 1:
        b = b.detach().cpu().unsqueeze(0).expand(num_frames, -1)
    elif not (b.dim() == 2 and b.shape[0] == num_frames):
        raise InputError(f"{name}: expected shape (K,) or ({num_frames}, K), got {tuple(b.shape)}")
    return b.detach().cpu()


def pose_metrics(pred_pose, pred_betas, gt_pose, gt_betas, body_model: "BodyModel",
                 frame_mask=None, fps: float | None = None) -> PoseErrors:
    """EM-POSE-protocol errors of one sequence.

    Both sides go through ``body_model.forward_joints`` with their own root orientation and shape
    and translation 0; the first 22 joints are compared. MPJAE needs only the local rotations and
    the model's kinematic tree and is computed in float64. Positions are compared in float64 after
    FK in the model's dtype.

    Args:
        pred_pose: ``(F, 66)`` axis-angle [root (3) | 21 body joints (63)] (radians), or
            ``(F, 22, 3)``, or ``(F, 22, 3, 3)`` rotation matrices; tensor or array.
        pred_betas: ``(F, K)`` or ``(K,)`` predicted shape (K <= body_model.num_betas; the
            reference uses the first frame's shape for a whole sequence, which is the caller's
            choice).
        gt_pose: same layout as ``pred_pose``.
        gt_betas: ``(F, K)`` or ``(K,)``.
        body_model: an ``empose_core.bodymodel.BodyModel`` with at least 22 joints.
        frame_mask: ``(F,)`` bool, frames to evaluate (e.g. from :func:`frame_split_mask`);
            None = all frames.
        fps: frame rate in Hz for jitter; None = no jitter.

    Returns:
        :class:`PoseErrors` with entries only for the masked-in frames.
    """
    Rp = _pose_rotations(pred_pose, "pred_pose")
    Rg = _pose_rotations(gt_pose, "gt_pose")
    if Rp.shape[0] != Rg.shape[0]:
        raise InputError(f"pred_pose has {Rp.shape[0]} frames but gt_pose has {Rg.shape[0]}")
    F = Rp.shape[0]
    bp = _betas(pred_betas, "pred_betas", F)
    bg = _betas(gt_betas, "gt_betas", F)
    if body_model.num_joints < NUM_BODY_JOINTS:
        raise InputError(f"body_model: has {body_model.num_joints} joints, the metrics need the "
                         f"{NUM_BODY_JOINTS} SMPL body joints")
    if frame_mask is None:
        mask = torch.ones(F, dtype=torch.bool)
    else:
        mask = _as_tensor(frame_mask, "frame_mask")
        if mask.dtype != torch.bool:
            raise InputError(f"frame_mask: expected bool, got {mask.dtype}")
        if mask.shape != (F,):
            raise InputError(f"frame_mask: expected shape ({F},), got {tuple(mask.shape)}")
        mask = mask.cpu()
    if fps is not None and not (isinstance(fps, (int, float)) and math.isfinite(fps) and fps > 0):
        raise InputError(f"fps: must be a positive number, got {fps!r}")

    parents = body_model.parents[:NUM_BODY_JOINTS]
    # jitter needs the unmasked neighbours of masked-in frames, so FK runs on every frame then
    sel = torch.arange(F) if fps is not None else torch.nonzero(mask).flatten()
    dev, dt = body_model.parents.device, _model_dtype(body_model)

    with torch.no_grad():
        def fk(R: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
            if sel.numel() == 0:
                return torch.zeros(0, NUM_BODY_JOINTS, 3, dtype=torch.float64)
            out = body_model.forward_joints(R[sel].to(device=dev, dtype=dt),
                                            b[sel].to(device=dev, dtype=dt), None)
            return out.joints[:, :NUM_BODY_JOINTS].to(device="cpu", dtype=torch.float64)

        jp, jg = fk(Rp, bp), fk(Rg, bg)
        m_sel = mask[sel]
        jp_m, jg_m = jp[m_sel], jg[m_sel]
        mpjpe = joint_position_errors(jp_m, jg_m, MPJPE_JOINTS) * _MM
        if jp_m.shape[0]:
            pa = pa_joint_position_errors(jp_m, jg_m, PA_FIT_JOINTS, MPJPE_JOINTS) * _MM
        else:
            pa = torch.zeros(0, len(MPJPE_JOINTS), dtype=torch.float64)
        mpjae = joint_angle_errors(Rp[mask], Rg[mask], parents, MPJAE_JOINTS) * _DEG
        if fps is not None:
            wm = jitter_window_mask(mask)
            jit = jitter(jp, fps)[wm][:, list(JITTER_JOINTS)]
            gjit = jitter(jg, fps)[wm][:, list(JITTER_JOINTS)]
        else:
            jit = gjit = None

    return PoseErrors(
        mpjpe_mm=mpjpe.numpy(), pa_mpjpe_mm=pa.numpy(), mpjae_deg=mpjae.numpy(),
        jitter=None if jit is None else jit.numpy(),
        gt_jitter=None if gjit is None else gjit.numpy(),
        frame_indices=torch.nonzero(mask).flatten().numpy().astype(np.int64),
        total_frames=F, fps=None if fps is None else float(fps))


def _model_dtype(body_model) -> torch.dtype:
    for buf in body_model.buffers():
        if buf.is_floating_point():
            return buf.dtype
    return torch.float32
