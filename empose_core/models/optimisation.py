"""The EM-POSE optimisation baseline: per-frame LBFGS on the sensor reconstruction loss with a pose prior.

Supplement section 3: for every frame t minimise

    L_r(x_t, z_t, beta) + rho1 ||z_t||^2 + rho2 ||beta||^2,

with LBFGS (step size 1.0, strong Wolfe line search), rho1 = 1e-6, rho2 = 1e-2, z_t in VPoser's
latent space. VPoser is not available, so this implementation uses :class:`~empose_core.models.prior.PosePrior`
(a Gaussian mixture over the 63 body axis-angle values fitted to generated motion): z is the
prior's whitened latent (``theta_body = m + L z``) and the ``rho1`` term is the prior's
regulariser ``2 (NLL - NLL_0)`` (``= ||z||^2`` for a single Gaussian). See
``docs/optimisation-baseline.md``.

L_r is the LGD reconstruction loss (:func:`empose_core.models.lgd.reconstruction_loss`): the sum over
valid sensors of the position distance (m) plus the Frobenius rotation distance, rendered by the
same :class:`~empose_core.models.render.SensorRenderer` (trans = 0, the subject's offsets, the
model's normalisation). A masked sensor contributes nothing, whatever its values.

Decisions (not in the supplement):

* **Warm start** (``warm_start=True``): frames are solved in order; frame t starts from frame t-1's
  solution (the first frame of a sequence from the prior mean, identity root, zero shape, with
  ``first_frame_iter`` iterations instead of ``max_iter``). The last solution is the returned
  ``state``, so consecutive chunks of one sequence continue. A frame without any valid sensor is
  not optimised: it keeps the previous solution. ``warm_start=False`` solves all frames of the
  batch at once from the prior mean (one LBFGS on the sum of the independent frame objectives;
  faster, but a shared line search).
* **Shape** (``shape='sequence'``, default): one beta per sequence, first fitted jointly with the
  poses of ``shape_frames`` evenly spaced frames (objective = the sum of those frames' objectives,
  each with ``rho2 ||beta||^2``), then held fixed while the poses are fitted frame by frame. With
  several chunks the shape of the first chunk is kept (as the reference keeps its first chunk's
  shape, reference-spec 7.2). ``shape='frame'``: beta is a variable of every frame (warm-started
  like the pose).
* The N sequences of a batch are solved together (their objectives summed: independent problems
  with a shared LBFGS line search and history).
* Everything runs in float32 (the renderer's dtype); the prior is evaluated in float64.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from empose_core.errors import InputError
from empose_core.models.lgd import POSE_DIM, SHAPE_DIM, reconstruction_loss
from empose_core.models.prior import POSE_BODY_DIM, PosePrior, load_pose_prior

SHAPE_MODES = ("sequence", "frame")
_STATE_KEYS = ("root", "z", "beta", "started", "beta_fixed")
NUM_SENSORS_IN = 12


@dataclass
class OptimisationConfig:
    """Settings of the optimisation baseline (one source of defaults; YAML section ``model:``)."""

    kind: str = "optimisation"
    sensors: str = "6"                 # '6' or '12'
    normalisation: str = "deploy"      # must match the batches: 'deploy' or 'paper'
    use_positions: bool = True         # position term of L_r
    use_orientations: bool = True      # rotation term of L_r
    body_model: str = "default"        # 'default' (embedded) or a model file
    prior: str = "default"             # 'default' (shipped pose_prior) or a prior directory
    rho1: float = 1e-6                 # pose prior weight (supplement: 1e-6 on ||z||^2)
    rho2: float = 1e-2                 # shape weight on ||beta||^2 (supplement: 1e-2)
    lr: float = 1.0                    # LBFGS step size (supplement: 1.0)
    max_iter: int = 30                 # LBFGS iterations per warm-started frame
    first_frame_iter: int = 200        # iterations from the prior mean (first frame, shape fit, warm_start=False)
    history_size: int = 20
    tolerance_grad: float = 1e-7
    tolerance_change: float = 1e-10
    warm_start: bool = True
    shape: str = "sequence"            # 'sequence' (one beta per sequence) or 'frame'
    shape_frames: int = 8              # frames of the joint shape fit (shape='sequence')

    def __post_init__(self) -> None:
        self.sensors = str(self.sensors)
        if self.kind != "optimisation":
            raise InputError(f"model.kind must be 'optimisation' for the optimisation baseline, got {self.kind!r}")
        if self.sensors not in ("6", "12"):
            raise InputError(f"model.sensors must be one of ['6', '12'], got {self.sensors!r}")
        if self.normalisation not in ("deploy", "paper"):
            raise InputError(f"model.normalisation must be one of ['deploy', 'paper'], got {self.normalisation!r}")
        if self.shape not in SHAPE_MODES:
            raise InputError(f"model.shape must be one of {list(SHAPE_MODES)}, got {self.shape!r}")
        if not (self.use_positions or self.use_orientations):
            raise InputError("model.use_positions and model.use_orientations are both false: no loss left")
        for key in ("rho1", "rho2"):
            if not getattr(self, key) >= 0:
                raise InputError(f"model.{key} must be >= 0, got {getattr(self, key)}")
        if not self.lr > 0:
            raise InputError(f"model.lr must be positive, got {self.lr}")
        for key in ("max_iter", "first_frame_iter", "history_size", "shape_frames"):
            if getattr(self, key) < 1:
                raise InputError(f"model.{key} must be >= 1, got {getattr(self, key)}")

    @property
    def num_sensors(self) -> int:
        return int(self.sensors)

    @property
    def is_lgd(self) -> bool:
        return False

    @property
    def use_mask(self) -> bool:  # no network input vector; Estimator.prepare reads it
        return False


class OptimisationBaseline(nn.Module):
    """Per-frame LBFGS fit of (root, pose latent, shape) to sensor measurements; usable where an Estimator is.

    Args:
        cfg: the settings (default :class:`OptimisationConfig`).
        body_model: a ``BodyModel`` (10 betas) to render with; default ``cfg.body_model`` in float32.
        prior: a :class:`PosePrior`; default ``load_pose_prior(cfg.prior)``.

    It has no trainable parameters (``state_dict`` holds only the prior's buffers).
    :meth:`forward` = :meth:`fit`, with the batch layout and outputs of ``Estimator.forward``.
    """

    def __init__(self, cfg: OptimisationConfig | None = None, body_model=None, prior: PosePrior | None = None):
        super().__init__()
        from empose_core.models.estimator import _body_model_for
        from empose_core.models.render import SensorRenderer
        from empose_core.sensors.sets import get_sensor_set

        self.cfg = cfg = cfg if cfg is not None else OptimisationConfig()
        if body_model is None:
            body_model = _body_model_for(cfg.body_model, torch.float32, "cpu")
        if body_model.num_betas != SHAPE_DIM:
            raise InputError(f"body_model: the optimisation baseline needs num_betas={SHAPE_DIM}, "
                             f"got {body_model.num_betas}")
        self.renderer = SensorRenderer(body_model, cfg.sensors, cfg.normalisation)
        self.active = tuple(get_sensor_set(cfg.sensors).indices)
        self.prior = prior if prior is not None else load_pose_prior(cfg.prior)
        self.eval()

    @property
    def body_model(self):
        return self.renderer.body_model

    @property
    def num_parameters(self) -> int:
        return 0

    def summary(self) -> dict[str, Any]:
        c = self.cfg
        return {"kind": c.kind, "sensors": c.num_sensors, "normalisation": c.normalisation, "input_dim": 0,
                "parameters": 0, "parts": {}, "prior_components": self.prior.num_components,
                "rho1": c.rho1, "rho2": c.rho2, "max_iter": c.max_iter}

    def prepare(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Validated active-sensor inputs (see ``Estimator.prepare``; same checks and layout)."""
        from empose_core.models.estimator import Estimator

        return Estimator.prepare(self, batch)  # type: ignore[arg-type]  # needs only .cfg and .active

    # -- objective ----------------------------------------------------------------------------------
    def _objective(self, root, z, beta, pos, rot, mask, off_t, off_r, per_row_beta_weight=True):
        """Per-row objective ``(R,)``: L_r + rho1 * prior regulariser (+ rho2 ||beta||^2).

        root ``(R, 3)``, z ``(R, 63)``, beta ``(R, 10)``, pos ``(R, M, 3)``, rot ``(R, M, 3, 3)``, mask ``(R, M)``,
        offsets ``(R, 12, 3)`` / ``(R, 12, 3, 3)``."""
        c = self.cfg
        theta = torch.cat([root, self.prior.decode(z)], dim=-1)
        p_hat, r_hat, _, _ = self.renderer(theta, beta, off_t, off_r)
        loss = reconstruction_loss(pos, rot, p_hat, r_hat, mask, c.use_positions, c.use_orientations)
        if c.rho1 > 0:
            loss = loss + c.rho1 * self.prior.regulariser(theta[:, 3:])
        if per_row_beta_weight and c.rho2 > 0:
            loss = loss + c.rho2 * (beta * beta).sum(-1)
        return loss

    def _lbfgs(self, params: list[torch.Tensor], closure_loss, max_iter: int) -> int:
        c = self.cfg
        opt = torch.optim.LBFGS(params, lr=c.lr, max_iter=max_iter, history_size=c.history_size,
                                tolerance_grad=c.tolerance_grad, tolerance_change=c.tolerance_change,
                                line_search_fn="strong_wolfe")

        def closure():
            opt.zero_grad()
            loss = closure_loss()
            loss.backward()
            return loss

        opt.step(closure)
        return int(opt.state[opt._params[0]].get("n_iter", 0))

    # -- fitting ------------------------------------------------------------------------------------
    def initial_state(self, n: int, dtype: torch.dtype = torch.float32, device="cpu") -> dict[str, torch.Tensor]:
        """The start of a sequence: identity root, the prior mean pose (z = 0), zero shape, nothing fitted."""
        return {"root": torch.zeros(n, 3, dtype=dtype, device=device),
                "z": torch.zeros(n, POSE_BODY_DIM, dtype=dtype, device=device),
                "beta": torch.zeros(n, SHAPE_DIM, dtype=dtype, device=device),
                "started": torch.zeros(n, dtype=torch.bool, device=device),
                "beta_fixed": torch.zeros(n, dtype=torch.bool, device=device)}

    @staticmethod
    def pack_state(st: dict[str, torch.Tensor]) -> tuple[torch.Tensor, ...]:
        """The carried state as a tuple in the nn.LSTM layout (batch on dim 1), so sequence selection
        works as for recurrent models: ``root (1, N, 3)``, ``z (1, N, 63)``, ``beta (1, N, 10)``,
        ``started (1, N)`` bool, ``beta_fixed (1, N)`` bool."""
        return tuple(st[k].detach()[None] for k in _STATE_KEYS)

    @staticmethod
    def unpack_state(state, n: int) -> dict[str, torch.Tensor]:
        if not isinstance(state, (tuple, list)) or len(state) != len(_STATE_KEYS):
            raise InputError(f"state: expected the {len(_STATE_KEYS)}-tuple returned by the previous fit "
                             f"({', '.join(_STATE_KEYS)}), got {type(state).__name__}")
        st = {k: v[0].clone() for k, v in zip(_STATE_KEYS, state)}
        if any(v.shape[0] != n for v in st.values()):
            raise InputError(f"state: holds {st['root'].shape[0]} sequences, the batch has {n}")
        return st

    def fit(self, batch: dict[str, torch.Tensor], state: tuple[torch.Tensor, ...] | None = None) -> dict[str, Any]:
        """Fit every frame of a batch of windows.

        Args:
            batch: ``positions`` ``(N, T, 12, 3)`` m, ``rotations`` ``(N, T, 12, 3, 3)``, optional ``mask``
                ``(N, T, 12)``, ``frame_valid`` ``(N, T)``, ``offset_t`` ``(N, 12, 3)``, ``offset_r``
                ``(N, 12, 3, 3)``: the layout of :mod:`empose_core.data.windows`, in the normalised frame
                of ``cfg.normalisation``.
            state: the ``state`` returned for the previous chunk of the same sequences (warm start), or None.
        Returns:
            dict with ``theta`` ``(N, T, 66)`` axis-angle [root | 21 body joints] (rad), ``beta`` ``(N, T, 10)``,
            ``joints`` ``(N, T, 22, 3)`` (m, FK with trans = 0), ``pelvis`` ``(N, T, 3)``, ``loss`` ``(N, T)``
            (final L_r per frame), ``iterations`` (LBFGS iterations run), ``history`` (one entry, as a
            baseline's), ``state`` (:meth:`pack_state`: the last solution per sequence) and ``inputs``.
        """
        inp = self.prepare(batch)
        pos, rot, mask = inp["positions"], inp["rotations"], inp["mask"]
        n, t, m = mask.shape
        dt, dev = pos.dtype, pos.device
        st = self.initial_state(n, dt, dev) if state is None else self.unpack_state(state, n)
        off_t, off_r = inp["offset_t"], inp["offset_r"]
        has = mask.any(-1)                                                  # (N, T) frames with data
        iters = 0
        root_out = torch.zeros(n, t, 3, dtype=dt, device=dev)
        z_out = torch.zeros(n, t, POSE_BODY_DIM, dtype=dt, device=dev)
        beta_out = torch.zeros(n, t, SHAPE_DIM, dtype=dt, device=dev)
        with torch.enable_grad():
            if self.cfg.shape == "sequence":
                iters += self._fit_sequence_shape(st, pos, rot, mask, has, off_t, off_r)
            if self.cfg.warm_start:
                for i in range(t):
                    iters += self._fit_frame(st, i, pos, rot, mask, has, off_t, off_r)
                    root_out[:, i], z_out[:, i], beta_out[:, i] = st["root"], st["z"], st["beta"]
            else:
                iters += self._fit_all(st, pos, rot, mask, has, off_t, off_r, root_out, z_out, beta_out)
        with torch.no_grad():
            theta = torch.cat([root_out, self.prior.decode(z_out)], dim=-1)
            rows = n * t
            ot = off_t[:, None].expand(n, t, NUM_SENSORS_IN, 3).reshape(rows, NUM_SENSORS_IN, 3)
            orr = off_r[:, None].expand(n, t, NUM_SENSORS_IN, 3, 3).reshape(rows, NUM_SENSORS_IN, 3, 3)
            p_hat, r_hat, joints, pelvis = self.renderer(theta.reshape(rows, POSE_DIM),
                                                         beta_out.reshape(rows, SHAPE_DIM), ot, orr)
            loss = reconstruction_loss(pos.reshape(rows, m, 3), rot.reshape(rows, m, 3, 3), p_hat, r_hat,
                                       mask.reshape(rows, m), self.cfg.use_positions, self.cfg.use_orientations)
        entry = {"theta": theta, "beta": beta_out, "positions": p_hat.reshape(n, t, m, 3),
                 "rotations": r_hat.reshape(n, t, m, 3, 3), "joints": joints.reshape(n, t, -1, 3)}
        return {"theta": theta, "beta": beta_out, "joints": entry["joints"], "pelvis": pelvis.reshape(n, t, 3),
                "loss": loss.reshape(n, t), "iterations": iters, "history": [entry],
                "state": self.pack_state(st), "inputs": inp}

    def forward(self, batch: dict[str, torch.Tensor], state=None) -> dict[str, Any]:
        """Same as :meth:`fit` (so evaluation code can call it like an ``Estimator``)."""
        return self.fit(batch, state)

    def _fit_sequence_shape(self, st, pos, rot, mask, has, off_t, off_r) -> int:
        """Joint fit of one beta per sequence with the poses of ``shape_frames`` evenly spaced valid frames."""
        todo = [b for b in range(pos.shape[0]) if not bool(st["beta_fixed"][b]) and bool(has[b].any())]
        if not todo:
            return 0
        k = self.cfg.shape_frames
        seq, frames = [], []
        for b in todo:
            valid = torch.nonzero(has[b]).flatten()
            pick = valid[torch.linspace(0, valid.numel() - 1, min(k, valid.numel())).round().long().unique()]
            seq += [b] * pick.numel()
            frames += pick.tolist()
        seq_t = torch.tensor(seq, device=pos.device)
        fr_t = torch.tensor(frames, device=pos.device)
        sel = torch.tensor(todo, device=pos.device)
        owner = torch.searchsorted(sel, seq_t)                                # row -> index into todo
        root = st["root"][seq_t].clone().requires_grad_(True)
        z = st["z"][seq_t].clone().requires_grad_(True)
        beta = st["beta"][sel].clone().requires_grad_(True)
        p, r, mk = pos[seq_t, fr_t], rot[seq_t, fr_t], mask[seq_t, fr_t]
        ot, orr = off_t[seq_t], off_r[seq_t]
        iters = self._lbfgs([root, z, beta], lambda: self._objective(root, z, beta[owner], p, r, mk, ot, orr).sum(),
                            self.cfg.first_frame_iter)
        st["beta"][sel] = beta.detach()
        st["beta_fixed"][sel] = True
        return iters

    def _fit_frame(self, st, i, pos, rot, mask, has, off_t, off_r) -> int:
        rows = torch.nonzero(has[:, i]).flatten()
        if rows.numel() == 0:
            return 0
        fresh = ~st["started"][rows]
        max_iter = self.cfg.first_frame_iter if bool(fresh.any()) else self.cfg.max_iter
        root = st["root"][rows].clone().requires_grad_(True)
        z = st["z"][rows].clone().requires_grad_(True)
        per_frame = self.cfg.shape == "frame"
        beta = st["beta"][rows].clone().requires_grad_(per_frame)
        p, r, mk = pos[rows, i], rot[rows, i], mask[rows, i]
        ot, orr = off_t[rows], off_r[rows]
        params = [root, z] + ([beta] if per_frame else [])
        iters = self._lbfgs(params, lambda: self._objective(root, z, beta, p, r, mk, ot, orr, per_frame).sum(),
                            max_iter)
        st["root"][rows], st["z"][rows] = root.detach(), z.detach()
        if per_frame:
            st["beta"][rows] = beta.detach()
        st["started"][rows] = True
        return iters

    def _fit_all(self, st, pos, rot, mask, has, off_t, off_r, root_out, z_out, beta_out) -> int:
        """``warm_start=False``: every valid frame at once from the prior mean."""
        n, t = has.shape
        b_idx, f_idx = torch.nonzero(has, as_tuple=True)
        per_frame = self.cfg.shape == "frame"
        beta_out[:] = st["beta"][:, None]
        if b_idx.numel() == 0:
            return 0
        nr = b_idx.numel()
        root = torch.zeros(nr, 3, dtype=pos.dtype, device=pos.device, requires_grad=True)
        z = torch.zeros(nr, POSE_BODY_DIM, dtype=pos.dtype, device=pos.device, requires_grad=True)
        beta = (st["beta"][b_idx] if per_frame else st["beta"]).clone().requires_grad_(per_frame)
        p, r, mk = pos[b_idx, f_idx], rot[b_idx, f_idx], mask[b_idx, f_idx]
        ot, orr = off_t[b_idx], off_r[b_idx]
        beta_rows = (lambda: beta) if per_frame else (lambda: beta[b_idx])
        params = [root, z] + ([beta] if per_frame else [])
        iters = self._lbfgs(params, lambda: self._objective(root, z, beta_rows(), p, r, mk, ot, orr, per_frame).sum(),
                            self.cfg.first_frame_iter)
        root_out[b_idx, f_idx], z_out[b_idx, f_idx] = root.detach(), z.detach()
        if per_frame:
            beta_out[b_idx, f_idx] = beta.detach()
        # frames without data: the prior mean (nothing to fit)
        st["root"], st["z"] = root_out[:, -1].clone(), z_out[:, -1].clone()
        st["started"][:] = True
        return iters


def build_optimisation_baseline(cfg: OptimisationConfig | None = None, device: torch.device | str = "cpu",
                                body_model=None, prior: PosePrior | None = None) -> OptimisationBaseline:
    """An :class:`OptimisationBaseline` (float32) on ``device``."""
    from empose_core.models.estimator import _body_model_for

    cfg = cfg if cfg is not None else OptimisationConfig()
    if body_model is None:
        body_model = _body_model_for(cfg.body_model, torch.float32, device)
    prior = prior if prior is not None else load_pose_prior(cfg.prior)
    return OptimisationBaseline(cfg, body_model=body_model, prior=prior.to(device))
