"""The two-stage denoiser in the streaming estimator: its lean per-frame path and the fallback hook.

:class:`LeanTwoStage` is the :class:`~empose_core.streaming.fast.LeanModel` of a ``two_stage``
estimator (:mod:`empose_core.models.two_stage`): the causal joint mapper is stepped one frame at a
time (hand-stepped LSTM, carried state), its joints and orientations feed the IK's init MLPs and N
LGD steps whose joint-loss gradient is computed in closed form (:func:`joint_loss_render`, no
autograd: the streaming path runs under ``torch.inference_mode``), and the final estimate's sensors
are rendered by the lean sensor renderer (for the world outputs, residuals and the confidence).
So a ``StreamingEstimator(two_stage_model)`` works like one on an LGD RNN: calibration,
normalisation, shape warm-up, resets, never NaN, ``run_offline``.

:class:`TwoStageFallback` plugs a second streaming estimator on a two-stage model into the
``fallback`` hook of an LGD RNN stream: it is stepped on **every** frame (``observe``), so the
mapper's recurrent state is always warm. On frames in which one of the model's sensors is missing:

* ``mode='fill'`` (default): the two-stage estimate's virtual sensors stand in for the missing ones
  in the LGD RNN's fit, at weight ``fill_weight`` (the streaming form of
  :class:`~empose_core.models.denoised.DenoisedEstimator`; the estimate stays the LGD RNN's own, so
  there is no hand-over; ``path='filled'``);
* ``mode='replace'``: the two-stage estimate replaces the LGD RNN's (cross-faded over
  ``transition_frames``; ``path='fallback'``).
"""
from __future__ import annotations

from dataclasses import dataclass

import torch

from empose_core.errors import InputError
from empose_core.models.denoised import DEFAULT_FILL_WEIGHT, check_fill_weight
from empose_core.models.lgd import POSE_DIM, analytic_pose, solve_shape
from empose_core.models.two_stage import NUM_JOINTS, joint_inputs_features, rest_bone_basis
from empose_core.streaming.fast import (_LOSS_EPS, FusedMLPPair, LeanLSTM, LeanModel, LeanRenderer, lgd_steps,
                                        _axis_angle_backward, _chain_backward, _iteration_const_dim, _mix, _mtv3,
                                        _rodrigues, _small_mm)
from empose_core.streaming.int8 import addmm, check_weight_format, maybe_int8
from empose_core.streaming.types import BodyEstimate, TrackerInput


@dataclass
class JointRender:
    """Joints ``(B, 22, 3)`` and global orientations ``(B, 22, 3, 3)`` of FK(theta, beta), trans = 0,
    with the joint-loss gradients ``grad_theta (B, 66)`` / ``grad_beta (B, 10)`` when asked for."""

    joints: torch.Tensor
    rotations: torch.Tensor
    grad_theta: torch.Tensor | None = None
    grad_beta: torch.Tensor | None = None


def joint_loss_render(r: LeanRenderer, theta: torch.Tensor, beta: torch.Tensor, joints: torch.Tensor | None = None,
                      rotations: torch.Tensor | None = None, grad: bool = False) -> JointRender:
    """FK of ``theta (B, 66)``, ``beta (B, 10)`` with the lean renderer's kinematic tables and, with
    ``grad``, the closed-form gradient of the IK's reconstruction loss
    ``L = sum_j ||X_j - J_j||_2 + ||G_j - R_j||_F`` (:func:`~empose_core.models.lgd.reconstruction_loss`
    on the 22 joints, all valid) with respect to theta and beta.

    The backward is the chain part of :meth:`LeanRenderer.render` with the joint positions and
    global rotations as the leaves: a world rotation at joint j turns its subtree about X_j, so
    ``dL/domega_j = sum_{k in sub(j)} (tau_k + X_k x gX_k) - X_j x sum_{k in sub(j)} gX_k``,
    ``tau_k = vee(gG_k G_k^T - G_k gG_k^T)``; then the right Jacobian to axis-angle, and the rest
    joints to beta through the joint shape directions. Tested against autograd of the body model.
    """
    b = theta.shape[0]
    aa = theta.reshape(b, NUM_JOINTS, 3)
    rloc = _rodrigues(aa, r.skew_basis, r.eye3)
    jr = _small_mm(beta, r.joint_shapedirs, r.joint_template.reshape(-1)).view(b, NUM_JOINTS, 3)
    g, x, gp, _ = r.forward_kinematics(rloc, jr)
    out = JointRender(x, g)
    if not grad:
        return out
    dp = x - joints
    ep = ((dp * dp).sum(-1) + _LOSS_EPS).sqrt()
    dr = g - rotations
    er = ((dr * dr).sum((-1, -2)) + _LOSS_EPS).sqrt()
    gx = dp / ep[..., None]
    gg = dr / er[..., None, None]
    g_local, s_f = _chain_backward(g, x, gg, gx, r.subtree_t)
    out.grad_theta = _axis_angle_backward(aa, g_local).reshape(b, POSE_DIM)
    gjr = _mix(_mtv3(gp, s_f), r.rel_matrix)
    out.grad_beta = _small_mm(gjr.reshape(b, -1), r.joint_shapedirs_t)
    return out


class LeanTwoStage(LeanModel):
    """Inference of a ``two_stage`` :class:`~empose_core.models.estimator.Estimator` on ``B`` rows
    without autograd (module docstring). The joint mapper must be causal (unidirectional).

    ``initial`` returns theta0 packed with the IK inputs, ``[theta0 (66) | x_ik (264)]``, so that the
    offline path (:meth:`StreamingEstimator.run_offline`), which slices theta0 by rows between
    ``initial`` and ``refine``, keeps every row's mapper output with it; ``refine`` unpacks it.
    """

    def __init__(self, estimator, offset_t: torch.Tensor | None = None, offset_r: torch.Tensor | None = None,
                 weights: str = "float32"):
        cfg = estimator.cfg
        if cfg.kind != "two_stage":
            raise InputError(f"LeanTwoStage needs a two_stage model, got {cfg.kind}")
        if cfg.normalisation != "deploy":
            raise InputError(f"model normalisation {cfg.normalisation!r}: streaming needs a model trained with "
                             "'deploy' normalisation (the 'paper' normalisation uses ground truth)")
        net = estimator.net
        if cfg.is_offline_only:
            raise InputError("the two-stage model's joint mapper is bidirectional (offline); it cannot run live "
                             "(train the mapper with model.causal: true)")
        ref = next(net.parameters())
        self.dtype, self.device = ref.dtype, ref.device
        self.weights = check_weight_format(weights, self.device, self.dtype)
        f = dict(dtype=self.dtype, device=self.device)
        self.cfg = cfg
        self.kind = cfg.kind
        self.estimator = estimator
        self.renderer = LeanRenderer(estimator, offset_t, offset_r)
        self.num_sensors = self.renderer.num_sensors
        self.lstm = LeanLSTM(net.mapper.rnn, **f, weights=weights)
        w = torch.cat([net.mapper.joints.weight.detach(), net.mapper.orientations.weight.detach()], 0)
        bias = torch.cat([net.mapper.joints.bias.detach(), net.mapper.orientations.bias.detach()], 0)
        self.head_w, self.head_b = maybe_int8(w.t().contiguous().to(**f), weights), bias.to(**f)
        lc = net.ik.cfg
        self.num_iterations = lc.num_iterations
        self.step_size = float(lc.step_size)
        self.use_gradient = bool(lc.use_gradient)
        self.analytic_init = bool(getattr(lc, "analytic_init", False))
        self.init_mlps = FusedMLPPair(net.ik.pose_init, net.ik.shape_init, **f, weights=weights)
        self.iter_mlps = FusedMLPPair(net.ik.pose_iter, net.ik.shape_iter, **f,
                                      const_dim=_iteration_const_dim(net.ik.pose_iter, net.ik.shape_iter,
                                                                     self.use_gradient), weights=weights)
        self.mapper = net.mapper
        # rest bones (child minus parent, beta = 0) and their shape derivative, for _shape_from_joints
        self._bone_parent, x0, dirs = rest_bone_basis(self.renderer.joint_template, self.renderer.joint_shapedirs)
        self._bone_x0, self._bone_dirs = x0.reshape(1, 1, -1), dirs[None, None]
        self._bone_x0_rest = self.renderer.joint_template.reshape(1, -1, 3)[:, :NUM_JOINTS]

    @property
    def recurrent(self) -> bool:
        return True

    def _mapper_outputs(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        from empose_core.rotations import rot6d_to_matrix

        o = addmm(self.head_b, h, self.head_w)
        j = o[:, :NUM_JOINTS * 3].reshape(-1, NUM_JOINTS, 3)
        r = rot6d_to_matrix(o[:, NUM_JOINTS * 3:].reshape(-1, NUM_JOINTS, 6))
        return j, r, joint_inputs_features(j, r)

    def initial(self, x: torch.Tensor, state, sequence: bool = False):
        """Mapper step(s) and the IK's initial estimate: ``x (B, D)`` sensor features -> packed
        ``[theta0 | x_ik]`` ``(B, 66 + 264)``, beta0 ``(B, 10)``, state."""
        h, state = self.lstm.sequence(x, state) if sequence else self.lstm.step(x, state)
        j, r, xik = self._mapper_outputs(h)
        th, be = self.init_mlps(xik)
        if self.analytic_init:
            th = th + analytic_pose(r)
            be = be + self._shape_from_joints(th, j)
        return torch.cat([th, xik], -1), be, state

    def _shape_from_joints(self, theta: torch.Tensor, joints: torch.Tensor) -> torch.Tensor:
        """Per-row least-squares shape ``(B, 10)`` of the bones of ``joints (B, 22, 3)`` for ``theta (B, 66)``
        (as :func:`~empose_core.models.lgd.shape_from_joints`, one row a window): each bone turned into
        its parent's rest frame is fitted to the rest bones of beta."""
        r = self.renderer
        b = theta.shape[0]
        rloc = _rodrigues(theta.reshape(b, NUM_JOINTS, 3), r.skew_basis, r.eye3)
        _, _, gp, _ = r.forward_kinematics(rloc, self._bone_x0_rest.expand(b, NUM_JOINTS, 3))
        j = joints.reshape(b, NUM_JOINTS, 3)
        d = _mtv3(gp[:, 1:], j[:, 1:] - j.index_select(1, self._bone_parent))  # (B, 21, 3)
        k = self._bone_dirs.shape[-1]
        return solve_shape(self._bone_x0.expand(b, 1, -1), self._bone_dirs.expand(b, 1, -1, k), d.reshape(b, 1, -1))

    def _ik_steps(self, xik: torch.Tensor, theta: torch.Tensor, beta: torch.Tensor,
                  hold_shape: bool) -> tuple[torch.Tensor, torch.Tensor]:
        b = xik.shape[0]
        tj = xik[:, :NUM_JOINTS * 3].reshape(b, NUM_JOINTS, 3)
        tr = xik[:, NUM_JOINTS * 3:].reshape(b, NUM_JOINTS, 3, 3)

        def grad(th, be):
            res = joint_loss_render(self.renderer, th, be, tj, tr, grad=True)
            return res.grad_theta, res.grad_beta

        return lgd_steps(self.iter_mlps, xik, theta, beta, self.num_iterations, self.step_size,
                         grad if self.use_gradient else None, hold_shape)

    def frame_core(self, pos, rot, mask, h, c, fixed, mean_beta, mean_beta0, deviation, rate, fit=None):
        """:meth:`LeanModel.frame_core` for the two-stage model (same arguments and outputs; ``fit`` is
        ignored: the IK fits the mapper's joints, not sensors)."""
        x = self.features(pos, rot, mask)
        packed, beta0, state = self.initial(x, None if h is None else (h, c))
        theta, xik = packed[:, :POSE_DIM], packed[:, POSE_DIM:]
        dev = deviation + rate * (beta0 - mean_beta0 - deviation)
        beta = mean_beta + dev if fixed else beta0
        theta, beta = self._ik_steps(xik, theta, beta, fixed)
        fin = self.renderer.render(theta, beta, pos, rot, mask)
        h, c = state
        return (theta, beta, beta0, dev, fin.positions, fin.rotations, fin.joints, fin.joint_rotations, fin.reference,
                fin.rest_pelvis, fin.pos_residual, fin.rot_residual, h, c)

    def refine(self, x, positions, rotations, mask, theta, beta, fixed_beta=None):
        """The IK's LGD steps from the packed ``[theta0 | x_ik]`` and the final sensor render."""
        theta, xik = theta[:, :POSE_DIM], theta[:, POSE_DIM:]
        if fixed_beta is not None:
            beta = fixed_beta
        theta, beta = self._ik_steps(xik, theta, beta, fixed_beta is not None)
        final = self.renderer.render(theta, beta, positions, rotations, mask, grad=False)
        return theta, beta, final


def make_lean(estimator, offset_t=None, offset_r=None, weights: str = "float32") -> LeanModel:
    """The lean inference object of ``estimator``'s kind (``weights``: see :class:`LeanModel`)."""
    if estimator.cfg.kind == "two_stage":
        return LeanTwoStage(estimator, offset_t, offset_r, weights)
    if not estimator.cfg.is_pose_model:
        raise InputError(f"a {estimator.cfg.kind} model is one stage of the two-stage denoiser, not a pose "
                         "estimator; combine the stages with: empose model combine --mapper ... --ik ...")
    return LeanModel(estimator, offset_t, offset_r, weights)


FALLBACK_MODES = ("fill", "replace")


class TwoStageFallback:
    """The two-stage denoiser as the ``fallback`` of a :class:`StreamingEstimator` (module docstring).

    Args:
        model: a ``two_stage`` checkpoint path / shipped name or Estimator.
        mode: ``'fill'`` (its virtual sensors stand in for the missing ones in the primary's fit) or
            ``'replace'`` (its estimate replaces the primary's).
        fill_weight: weight of a filled-in sensor in the primary's reconstruction loss (``'fill'``), in [0, 1].
        **kwargs: passed to its own :class:`StreamingEstimator` (calibration, threads, shape settings;
            use the same as the primary stream). ``fallback`` is not allowed.
    """

    def __init__(self, model="two_stage_12", mode: str = "fill", fill_weight: float = DEFAULT_FILL_WEIGHT,
                 **kwargs):
        from empose_core.streaming.estimator import StreamingEstimator

        if "fallback" in kwargs:
            raise InputError("TwoStageFallback: the two-stage stream cannot itself have a fallback")
        if mode not in FALLBACK_MODES:
            raise InputError(f"fallback mode must be one of {list(FALLBACK_MODES)}, got {mode!r}")
        self.fill_weight = check_fill_weight(fill_weight, "fill_weight")
        self.stream = StreamingEstimator(model, **kwargs)
        if self.stream.kind != "two_stage":
            raise InputError(f"fallback model: a {self.stream.kind} model, not a two_stage one")
        self.mode = mode
        # only a fill-in hook offers fill_readings: the primary stream adds the fill-in to its core for it
        self.fill_readings = self._fill_readings if mode == "fill" else None
        self.last: BodyEstimate | None = None
        self._last_stamp: float | None = None

    def observe(self, frame: TrackerInput) -> None:
        """Step the two-stage stream on every frame (called by the primary stream before its own step)."""
        self.last = self.stream.step(frame)
        self._last_stamp = float(frame.timestamp)

    def set_calibration(self, calibration) -> None:
        self.stream.set_calibration(calibration)

    def reset(self) -> None:
        self.stream.reset()
        self.last = None

    def _current(self, frame: TrackerInput) -> bool:
        return self.last is not None and self._last_stamp == float(frame.timestamp) and self.last.valid

    def _fill_readings(self, frame: TrackerInput):
        """``fill_readings`` in ``'fill'`` mode (None in ``'replace'`` mode): ``(positions (12, 3), rotations
        (12, 3, 3), available (12,), weight)`` of the two-stage estimate of ``frame`` in the normalised
        frame (:meth:`StreamingEstimator.fill_readings`), or None (no valid two-stage estimate of it)."""
        if not self._current(frame):
            return None
        r = self.stream.fill_readings()
        return None if r is None else (*r, self.fill_weight)

    def __call__(self, frame: TrackerInput, primary: BodyEstimate) -> BodyEstimate | None:
        if self.mode != "replace" or not self._current(frame):
            return None
        return self.last
