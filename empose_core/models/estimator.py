"""One interface for every estimator kind: network + sensor renderer + feature building.

Training, evaluation and streaming all call :meth:`Estimator.forward` on a batch dict in the
layout of :mod:`empose_core.data.windows` (12 sensors in network order, normalised frame); the
6-sensor subset of a 6-sensor model is taken here.

Frames and units: the normalised frame of ``cfg.normalisation`` (SMPL axes: y up, facing +z,
+x = the subject's left), metres, radians. theta is axis-angle [root (3) | 21 body joints (63)],
beta 10 shape coefficients; joints are the 22 body joints of FK(theta, beta) with trans = 0.
"""
from __future__ import annotations

from typing import Any

import torch
from torch import nn

from empose_core.errors import InputError
from empose_core.models.config import ModelConfig, build_model, count_parameters
from empose_core.models.features import build_features
from empose_core.models.lgd import POSE_DIM, SHAPE_DIM

NUM_SENSORS_IN = 12


def _body_model_for(spec: str, dtype: torch.dtype, device: torch.device | str, like=None):
    """A BodyModel for the config's ``body_model`` spec on ``device``/``dtype`` (10 betas)."""
    from empose_core.bodymodel import BodyModel, default_body_model, load_body_model_data

    if like is not None:
        if like.dtype == dtype and like.device == torch.device(device):
            return like
        if spec == "default":
            return default_body_model(num_betas=like.num_betas, dtype=dtype, device=device)
        return BodyModel(like.data, num_betas=like.num_betas, dtype=dtype, device=device)
    if spec == "default":
        return default_body_model(num_betas=SHAPE_DIM, dtype=dtype, device=device)
    return BodyModel(load_body_model_data(spec), num_betas=SHAPE_DIM, dtype=dtype, device=device)


class Estimator(nn.Module):
    """Network of ``cfg.kind`` with its :class:`~empose_core.models.render.SensorRenderer`.

    Args:
        cfg: the model config.
        body_model: a ``BodyModel`` (10 betas) to render with; default: ``cfg.body_model`` loaded
            in float32 on the CPU. It is not part of ``state_dict`` (checkpoints hold only the
            network). ``.to(device/dtype)`` re-binds a body model of the new device and dtype.

    ``state_dict()`` keys are those of ``self.net`` prefixed by ``net.``.
    """

    def __init__(self, cfg: ModelConfig, body_model=None):
        super().__init__()
        from empose_core.models.render import SensorRenderer
        from empose_core.sensors.sets import get_sensor_set

        self.cfg = cfg
        self.net = build_model(cfg)
        if body_model is None:
            body_model = _body_model_for(cfg.body_model, torch.float32, "cpu")
        if body_model.num_betas != SHAPE_DIM:
            raise InputError(f"body_model: the estimator needs num_betas={SHAPE_DIM}, got {body_model.num_betas}")
        self.renderer = SensorRenderer(body_model, cfg.sensors, cfg.normalisation)
        self.active = tuple(get_sensor_set(cfg.sensors).indices)
        # a DistributedDataParallel wrapper of self.net used in training mode (not a submodule)
        object.__setattr__(self, "_parallel", None)

    # -- plumbing ---------------------------------------------------------------------------------
    @property
    def body_model(self):
        return self.renderer.body_model

    @property
    def num_parameters(self) -> int:
        return count_parameters(self.net)

    def set_parallel(self, wrapper: nn.Module | None) -> None:
        """Use ``wrapper`` (e.g. ``DistributedDataParallel(self.net)``) instead of ``self.net`` while
        training; evaluation always calls the bare network (no collectives)."""
        object.__setattr__(self, "_parallel", wrapper)

    def _apply(self, fn, *args, **kwargs):
        out = super()._apply(fn, *args, **kwargs)
        ref = next((p for p in self.net.parameters() if p.is_floating_point()), None)
        bm = self.renderer.body_model
        if ref is not None and (bm.dtype != ref.dtype or bm.device != ref.device):
            from empose_core.models.render import SensorRenderer

            new_bm = _body_model_for(self.cfg.body_model, ref.dtype, ref.device, like=bm)
            self.renderer = SensorRenderer(new_bm, self.cfg.sensors, self.cfg.normalisation).to(ref.device)
        return out

    def summary(self) -> dict[str, Any]:
        """Parameter counts per top-level part of the network, and the input width."""
        from empose_core.models.features import input_size

        parts = {name: count_parameters(m) for name, m in self.net.named_children()}
        own = sum(p.numel() for p in self.net.parameters(recurse=False) if p.requires_grad)
        if own:
            parts["(own)"] = own
        c = self.cfg
        return {"kind": c.kind, "sensors": c.num_sensors, "normalisation": c.normalisation,
                "input_dim": input_size(c.num_sensors, c.use_positions, c.use_orientations, c.use_mask),
                "parameters": self.num_parameters, "parts": parts}

    # -- inputs -------------------------------------------------------------------------------------
    def prepare(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Active-sensor inputs of a batch: positions ``(N, T, M, 3)``, rotations ``(N, T, M, 3, 3)``,
        mask ``(N, T, M)`` (AND frame_valid), features x ``(N, T, D)``, offsets ``(N, 12, 3)`` /
        ``(N, 12, 3, 3)``, frame_valid ``(N, T)``.

        Accepts 12-sensor inputs (the subset is taken) or inputs with exactly the model's M sensors.
        Missing ``mask`` = all valid; missing offsets = none (zero translation, identity rotation).

        Raises:
            InputError: a missing key, wrong shapes, or NaN/inf in a valid sensor.
        """
        for key in ("positions", "rotations"):
            if key not in batch:
                raise InputError(f"batch: missing key {key!r} (see empose_core.data.windows for the layout)")
        pos, rot = batch["positions"], batch["rotations"]
        if pos.dim() != 4 or pos.shape[-1] != 3:
            raise InputError(f"batch['positions'] must be (N, T, S, 3), got {tuple(pos.shape)}")
        n, t, s = pos.shape[:3]
        if rot.shape != (n, t, s, 3, 3):
            raise InputError(f"batch['rotations'] must be ({n}, {t}, {s}, 3, 3), got {tuple(rot.shape)}")
        m_act = len(self.active)
        if s not in (NUM_SENSORS_IN, m_act):
            raise InputError(f"batch['positions'] has {s} sensors; the model needs {NUM_SENSORS_IN} (network "
                             f"order) or its own {m_act}")
        mask = batch.get("mask")
        if mask is None:
            mask = torch.ones(n, t, s, dtype=torch.bool, device=pos.device)
        elif mask.shape != (n, t, s):
            raise InputError(f"batch['mask'] must be ({n}, {t}, {s}), got {tuple(mask.shape)}")
        mask = mask.to(torch.bool)
        fv = batch.get("frame_valid")
        if fv is not None:
            if fv.shape != (n, t):
                raise InputError(f"batch['frame_valid'] must be ({n}, {t}), got {tuple(fv.shape)}")
            mask = mask & fv.to(torch.bool)[..., None]
        if s == NUM_SENSORS_IN and m_act != NUM_SENSORS_IN:
            idx = torch.tensor(self.active, device=pos.device)
            pos, rot, mask = pos.index_select(2, idx), rot.index_select(2, idx), mask.index_select(2, idx)
        # masked entries may hold anything (NaN from a dropped reading): zero them before the check
        pos = torch.where(mask[..., None], pos, torch.zeros((), dtype=pos.dtype, device=pos.device))
        rot = torch.where(mask[..., None, None], rot, torch.zeros((), dtype=rot.dtype, device=rot.device))
        if not (bool(torch.isfinite(pos).all()) and bool(torch.isfinite(rot).all())):
            raise InputError("batch: NaN or inf in the positions/rotations of a sensor marked valid")
        c = self.cfg
        x = build_features(pos, rot, mask, c.use_positions, c.use_orientations, c.use_mask)
        off_t, off_r = batch.get("offset_t"), batch.get("offset_r")
        dt, dev = pos.dtype, pos.device
        if off_t is None:
            off_t = torch.zeros(n, NUM_SENSORS_IN, 3, dtype=dt, device=dev)
        if off_r is None:
            off_r = torch.eye(3, dtype=dt, device=dev).expand(n, NUM_SENSORS_IN, 3, 3)
        if off_t.dim() == 2:
            off_t = off_t.expand(n, *off_t.shape)
        if off_r.dim() == 3:
            off_r = off_r.expand(n, *off_r.shape)
        if off_t.shape != (n, NUM_SENSORS_IN, 3) or off_r.shape != (n, NUM_SENSORS_IN, 3, 3):
            raise InputError(f"batch offsets must be offset_t ({n}, 12, 3) and offset_r ({n}, 12, 3, 3) (all 12 "
                             f"sensors), got {tuple(off_t.shape)} and {tuple(off_r.shape)}")
        if fv is None:
            fv = torch.ones(n, t, dtype=torch.bool, device=dev)
        return {"x": x, "positions": pos, "rotations": rot, "mask": mask, "offset_t": off_t.to(dt),
                "offset_r": off_r.to(dt), "frame_valid": fv.to(torch.bool)}

    # -- forward ------------------------------------------------------------------------------------
    def forward(self, batch: dict[str, torch.Tensor], state=None) -> dict[str, Any]:
        """Estimate body parameters for a batch of windows.

        Args:
            batch: ``positions`` ``(N, T, 12, 3)`` m, ``rotations`` ``(N, T, 12, 3, 3)``, optional
                ``mask`` ``(N, T, 12)`` bool, ``frame_valid`` ``(N, T)`` bool (padding / no reference
                frame: excluded everywhere), ``offset_t`` ``(N, 12, 3)`` m and ``offset_r``
                ``(N, 12, 3, 3)`` (the subject's offsets, rendering only).
            state: recurrent state from the previous chunk of the same sequences (LSTM kinds).
        Returns:
            dict with ``theta`` ``(N, T, 66)``, ``beta`` ``(N, T, 10)``, ``joints`` ``(N, T, 22, 3)``,
            ``pelvis`` ``(N, T, 3)`` (pelvis joint in the normalised frame, relative to its origin),
            ``history`` (list of dicts ``theta, beta, positions (N, T, M, 3), rotations
            (N, T, M, 3, 3), joints``: the N+1 LGD estimates, or the single estimate of a baseline),
            ``state`` and ``inputs`` (the :meth:`prepare` dict, for the losses).
        """
        kind = self.cfg.kind
        if kind == "lgd_ik":
            return self._forward_ik(batch)
        inp = self.prepare(batch)
        n, t = inp["x"].shape[:2]
        if kind == "joint_mapper":
            net = self._parallel if (self.training and self._parallel is not None) else self.net
            out = net(inp["x"], state=state, frame_mask=inp["frame_valid"])
            j, r = out["joints"], out["joint_rotations"]
            if not self.training:
                j, r = j.detach(), r.detach()
            return {"theta": None, "beta": None, "joints": j, "joint_rotations": r, "pelvis": None, "history": [],
                    "state": out["state"], "inputs": inp}
        rows = n * t
        off_t = inp["offset_t"][:, None].expand(n, t, NUM_SENSORS_IN, 3).reshape(rows, NUM_SENSORS_IN, 3)
        off_r = inp["offset_r"][:, None].expand(n, t, NUM_SENSORS_IN, 3, 3).reshape(rows, NUM_SENSORS_IN, 3, 3)
        net = self._parallel if (self.training and self._parallel is not None) else self.net
        pelvis: list[torch.Tensor] = []

        def render(theta, beta):
            p, r, j, pv = self.renderer(theta, beta, off_t, off_r)
            pelvis[:] = [pv]
            return p, r, j

        if self.cfg.is_lgd:
            pos, rot, weight = self._fitted_readings(inp, batch.get("fill"))
            out = net(inp["x"], pos, rot, weight, render, state=state, frame_mask=inp["frame_valid"])
            history = [self._entry(h, n, t) for h in out["history"]]
            theta, beta, state = out["theta"], out["beta"], out["state"]
        elif self.cfg.kind == "two_stage":
            return self._forward_two_stage(net, inp, state, render, n, t)
        else:
            out = net(inp["x"], state=state, frame_mask=inp["frame_valid"])
            theta, beta, state = out["theta"], out["beta"], out["state"]
            p, r, j = render(theta.reshape(rows, POSE_DIM), beta.reshape(rows, SHAPE_DIM))
            history = [self._entry((theta, beta, p, r, j), n, t)]
        pv = pelvis[-1].reshape(n, t, 3)
        if not self.training:  # uniform for all kinds (LGDModel detaches its outputs in eval mode)
            pv, theta, beta = pv.detach(), theta.detach(), beta.detach()
            history = [{k: v.detach() for k, v in h.items()} for h in history]
        return {"theta": theta, "beta": beta, "joints": history[-1]["joints"], "pelvis": pv,
                "history": history, "state": state, "inputs": inp}

    def _fitted_readings(self, inp: dict[str, torch.Tensor], fill: dict[str, Any] | None):
        """The readings the LGD steps fit: the measurements, plus, with ``fill``, substitutes for the
        missing sensors of valid frames (``models.denoised``). Returns positions ``(N, T, M, 3)``,
        rotations ``(N, T, M, 3, 3)`` and the per-sensor weights of the reconstruction loss (the bool
        mask, or with ``fill`` floats: 1 measured, ``fill['weight']`` substituted, 0 neither).

        ``fill``: ``positions`` ``(N, T, M, 3)`` and ``rotations`` ``(N, T, M, 3, 3)`` in the model's
        sensor order and normalised frame, ``weight`` a float in [0, 1]. The network's inputs
        (``inp['x']``) are not changed: its LSTM sees the sensors as missing, as in training."""
        pos, rot, mask = inp["positions"], inp["rotations"], inp["mask"]
        if fill is None:
            return pos, rot, mask
        fp, fr = fill["positions"], fill["rotations"]
        if fp.shape != pos.shape or fr.shape != rot.shape:
            raise InputError(f"batch['fill']: positions {tuple(fp.shape)} / rotations {tuple(fr.shape)} must match the "
                             f"model's inputs {tuple(pos.shape)} / {tuple(rot.shape)}")
        sub = ~mask & inp["frame_valid"][..., None]
        pos = torch.where(sub[..., None], fp.to(pos.dtype), pos)
        rot = torch.where(sub[..., None, None], fr.to(rot.dtype), rot)
        return pos, rot, mask.to(pos.dtype) + float(fill["weight"]) * sub.to(pos.dtype)

    # -- two-stage denoiser (models.two_stage) -----------------------------------------------------
    def _offsets_rows(self, inp: dict[str, torch.Tensor], n: int, t: int):
        rows = n * t
        off_t = inp["offset_t"][:, None].expand(n, t, NUM_SENSORS_IN, 3).reshape(rows, NUM_SENSORS_IN, 3)
        off_r = inp["offset_r"][:, None].expand(n, t, NUM_SENSORS_IN, 3, 3).reshape(rows, NUM_SENSORS_IN, 3, 3)
        return off_t, off_r

    def prepare_ik(self, batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Inputs of an ``lgd_ik`` model: ``ik_joints`` ``(N, T, 22, 3)`` m and ``ik_rotations``
        ``(N, T, 22, 3, 3)`` (e.g. a joint mapper's output, or noisy ground truth from the training
        windows), else the ground truth ``joints`` / ``joint_rotations``. Returns the :meth:`prepare`
        layout with the 22 joints as the "sensors" (mask all true)."""
        from empose_core.models.two_stage import NUM_JOINTS, joint_inputs_features

        keys = ("ik_joints", "ik_rotations") if "ik_joints" in batch else ("joints", "joint_rotations")
        for key in keys:
            if key not in batch:
                raise InputError(f"batch: an lgd_ik model needs {keys[0]!r} and {keys[1]!r} (22 joints and their "
                                 f"orientations); missing {key!r}")
        j, r = batch[keys[0]][:, :, :NUM_JOINTS], batch[keys[1]][:, :, :NUM_JOINTS]
        n, t = j.shape[:2]
        if j.shape != (n, t, NUM_JOINTS, 3) or r.shape != (n, t, NUM_JOINTS, 3, 3):
            raise InputError(f"batch[{keys[0]!r}] / [{keys[1]!r}] must be (N, T, 22, 3) / (N, T, 22, 3, 3), got "
                             f"{tuple(j.shape)} / {tuple(r.shape)}")
        if not (bool(torch.isfinite(j).all()) and bool(torch.isfinite(r).all())):
            raise InputError(f"batch: NaN or inf in {keys[0]!r} / {keys[1]!r}")
        dt, dev = j.dtype, j.device
        fv = batch.get("frame_valid")
        fv = torch.ones(n, t, dtype=torch.bool, device=dev) if fv is None else fv.to(torch.bool)
        off_t, off_r = batch.get("offset_t"), batch.get("offset_r")
        if off_t is None:
            off_t = torch.zeros(n, NUM_SENSORS_IN, 3, dtype=dt, device=dev)
        if off_r is None:
            off_r = torch.eye(3, dtype=dt, device=dev).expand(n, NUM_SENSORS_IN, 3, 3)
        mask = torch.ones(n, t, NUM_JOINTS, dtype=torch.bool, device=dev)
        return {"x": joint_inputs_features(j, r), "positions": j, "rotations": r, "mask": mask,
                "offset_t": off_t.to(dt), "offset_r": off_r.to(dt), "frame_valid": fv}

    def _final_sensors(self, theta: torch.Tensor, beta: torch.Tensor, inp: dict[str, torch.Tensor], n: int, t: int):
        """Sensors and pelvis of a final (theta, beta) ``(N, T, ...)``, without autograd."""
        off_t, off_r = self._offsets_rows(inp, n, t)
        with torch.no_grad():
            p, r, j, pv = self.renderer(theta.detach().reshape(n * t, POSE_DIM), beta.detach().reshape(n * t, SHAPE_DIM),
                                        off_t, off_r)
        return p, r, j, pv.reshape(n, t, 3)

    def _joint_renderer(self):
        from empose_core.models.two_stage import JointRenderer

        return JointRenderer(self.body_model, full_mesh=getattr(self, "reference_style", False))

    def _forward_ik(self, batch: dict[str, torch.Tensor]) -> dict[str, Any]:
        inp = self.prepare_ik(batch)
        n, t = inp["x"].shape[:2]
        net = self._parallel if (self.training and self._parallel is not None) else self.net
        out = net(inp["x"], inp["positions"], inp["rotations"], inp["mask"], self._joint_renderer(),
                  frame_mask=inp["frame_valid"])
        history = [self._entry(h, n, t) for h in out["history"]]
        theta, beta = out["theta"], out["beta"]
        *_, pv = self._final_sensors(theta, beta, inp, n, t)
        if not self.training:
            theta, beta = theta.detach(), beta.detach()
            history = [{k: v.detach() for k, v in h.items()} for h in history]
        return {"theta": theta, "beta": beta, "joints": history[-1]["joints"], "pelvis": pv, "history": history,
                "state": None, "inputs": inp}

    def _forward_two_stage(self, net, inp: dict[str, torch.Tensor], state, render, n: int, t: int) -> dict[str, Any]:
        """Joint mapper on the sensors, then the LGD IK on its joints; the returned ``history`` holds
        one entry with the sensors rendered from the final estimate (for residuals and confidence)."""
        from empose_core.models.two_stage import NUM_JOINTS, joint_inputs_features

        m = net.mapper(inp["x"], state=state, frame_mask=inp["frame_valid"])
        mj, mr = m["joints"], m["joint_rotations"]
        mask = torch.ones(n, t, NUM_JOINTS, dtype=torch.bool, device=mj.device)
        out = net.ik(joint_inputs_features(mj, mr), mj, mr, mask, self._joint_renderer(),
                     frame_mask=inp["frame_valid"])
        theta, beta = out["theta"].detach(), out["beta"].detach()
        p, r, j, pv = self._final_sensors(theta, beta, inp, n, t)
        entry = self._entry((theta, beta, p, r, j), n, t)
        return {"theta": theta, "beta": beta, "joints": entry["joints"], "pelvis": pv, "history": [entry],
                "state": m["state"], "inputs": inp, "mapper": {"joints": mj.detach(), "joint_rotations": mr.detach()}}

    @staticmethod
    def _entry(h, n: int, t: int) -> dict[str, torch.Tensor]:
        theta, beta, p, r, j = h
        return {"theta": theta.reshape(n, t, POSE_DIM), "beta": beta.reshape(n, t, SHAPE_DIM),
                "positions": p.reshape(n, t, *p.shape[1:]), "rotations": r.reshape(n, t, *r.shape[1:]),
                "joints": j.reshape(n, t, -1, 3)}


def build_estimator(cfg: ModelConfig, device: torch.device | str = "cpu", dtype: torch.dtype = torch.float32,
                    body_model=None) -> Estimator:
    """An :class:`Estimator` with its body model on ``device``/``dtype``."""
    if body_model is None:
        body_model = _body_model_for(cfg.body_model, dtype, device)
    return Estimator(cfg, body_model=body_model).to(device=device, dtype=dtype)
