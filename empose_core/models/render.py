"""Virtual sensors of a body estimate, in the normalised frame of the measurements (the LGD renderer)."""
from __future__ import annotations

import torch
from torch import nn

from empose_core.sensors.sets import ROOT_PROXY_SENSOR, SENSOR_SET_12, get_sensor_set
from empose_core.sensors.virtual import VirtualSensors


class SensorRenderer(nn.Module):
    """Renders the active sensors (and 22 joints) of body parameters.

    The body is posed with trans = 0 and the (normalised) root orientation theta[:3], as in the
    reference. In ``deploy`` normalisation the measured positions are relative to the root-proxy
    (back) sensor, so the rendered positions are made relative to the rendered back sensor too.

    Args:
        body_model: a ``BodyModel`` (not stored in this module's state_dict).
        sensor_set: the model's active sensors ('6', '12' or names).
        normalisation: 'paper' or 'deploy'.
    """

    def __init__(self, body_model, sensor_set="6", normalisation: str = "deploy"):
        super().__init__()
        self.sensors = VirtualSensors(body_model, SENSOR_SET_12)
        active = get_sensor_set(sensor_set)
        self.register_buffer("active", torch.tensor(active.indices, dtype=torch.long), persistent=False)
        self.normalisation = normalisation
        self.root_index = SENSOR_SET_12.index(ROOT_PROXY_SENSOR)

    @property
    def body_model(self):
        return self.sensors.body_model

    def forward(self, theta: torch.Tensor, beta: torch.Tensor, offset_t: torch.Tensor, offset_r: torch.Tensor):
        """``theta`` ``(B, 66)``, ``beta`` ``(B, 10)``, offsets ``(B, 12, 3)`` / ``(B, 12, 3, 3)`` (or one
        ``(12, ...)`` for all rows) -> positions ``(B, M, 3)``, rotations ``(B, M, 3, 3)``, joints ``(B, 22, 3)``
        and the pelvis relative to the normalisation origin ``(B, 3)``."""
        sp, body = self.sensors.forward_with_body(theta.reshape(-1, 22, 3), beta, None, offsets=(offset_t, offset_r))
        p, r = sp.positions, sp.rotations
        joints = body.joints[:, :22]
        pelvis = joints[:, 0]
        if self.normalisation == "deploy":
            ref = p[:, self.root_index]
            p = p - ref[:, None]
            pelvis = pelvis - ref
        return p.index_select(1, self.active), r.index_select(1, self.active), joints, pelvis

    def bind(self, offset_t: torch.Tensor, offset_r: torch.Tensor):
        """A ``render(theta, beta) -> (positions, rotations, joints)`` closure for :class:`LGDModel`."""
        def render(theta, beta):
            p, r, j, _ = self(theta, beta, offset_t, offset_r)
            return p, r, j
        return render
