"""Direct-regression learning baselines of EM-POSE (supplement section 4, reference-spec 5.3).

Both map the per-frame input vector x to theta (66 axis-angle) and beta (10) directly:
* ``ResNetBaseline``: frame-wise, Linear(D->1024) then 5 residual dense blocks then Linear(->66).
* ``BiRNNBaseline``: 2 bidirectional LSTM layers of 256 then Linear(512->66).
The shape head is an MLP (hidden 256, no BatchNorm) on the features, averaged over the window.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from empose_core.models.features import input_size
from empose_core.models.layers import MLP, ResidualBlock
from empose_core.models.lgd import POSE_DIM, SHAPE_DIM


@dataclass
class BaselineConfig:
    kind: str = "birnn"             # 'birnn' | 'resnet'
    num_sensors: int = 6
    use_positions: bool = True
    use_orientations: bool = True
    use_mask: bool = False
    hidden: int = 256               # 256 for BiRNN, 1024 for ResNet
    num_layers: int = 2             # LSTM layers (BiRNN) or residual blocks (ResNet: 5)
    bidirectional: bool = True
    causal: bool = False            # unidirectional LSTM (for live use); BiRNN only
    input_dropout: float = 0.0
    shape_hidden: int = 256
    shape_dropout: float = 0.0
    average_shape: bool = True

    @property
    def input_dim(self) -> int:
        return input_size(self.num_sensors, self.use_positions, self.use_orientations, self.use_mask)


class _ShapeHead(nn.Module):
    def __init__(self, n_in: int, cfg: BaselineConfig):
        super().__init__()
        self.mlp = MLP(n_in, SHAPE_DIM, cfg.shape_hidden, 2, cfg.shape_dropout, batch_norm=False)
        self.average = cfg.average_shape

    def forward(self, h: torch.Tensor, frame_mask: torch.Tensor | None) -> torch.Tensor:
        beta = self.mlp(h)
        if not self.average:
            return beta
        if frame_mask is None:
            return beta.mean(1, keepdim=True).expand_as(beta)
        w = frame_mask.to(beta.dtype)[..., None]
        return ((beta * w).sum(1, keepdim=True) / w.sum(1, keepdim=True).clamp_min(1.0)).expand_as(beta)


class ResNetBaseline(nn.Module):
    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.cfg = cfg
        self.inp = nn.Linear(cfg.input_dim, cfg.hidden)
        self.blocks = nn.Sequential(*[ResidualBlock(cfg.hidden) for _ in range(cfg.num_layers)])
        self.pose = nn.Linear(cfg.hidden, POSE_DIM)
        self.shape = _ShapeHead(cfg.hidden, cfg)

    def forward(self, x: torch.Tensor, state=None, frame_mask=None):
        """``x`` ``(N, T, D)`` -> dict(theta ``(N, T, 66)``, beta ``(N, T, 10)``, state=None)."""
        h = self.blocks(self.inp(x))
        return {"theta": self.pose(h), "beta": self.shape(h, frame_mask), "state": None}


class BiRNNBaseline(nn.Module):
    def __init__(self, cfg: BaselineConfig):
        super().__init__()
        self.cfg = cfg
        bidir = cfg.bidirectional and not cfg.causal
        self.input_dropout = nn.Dropout(cfg.input_dropout) if cfg.input_dropout > 0 else nn.Identity()
        self.rnn = nn.LSTM(cfg.input_dim, cfg.hidden, cfg.num_layers, batch_first=True, bidirectional=bidir)
        feat = cfg.hidden * (2 if bidir else 1)
        self.pose = nn.Linear(feat, POSE_DIM)
        self.shape = _ShapeHead(feat, cfg)

    def forward(self, x: torch.Tensor, state=None, frame_mask=None):
        """``x`` ``(N, T, D)`` -> dict(theta ``(N, T, 66)``, beta ``(N, T, 10)``, state)."""
        h, state = self.rnn(self.input_dropout(x), state)
        return {"theta": self.pose(h), "beta": self.shape(h, frame_mask), "state": state}
