"""Network building blocks with the layer structure of the EM-POSE reference (reference-spec 5.1)."""
from __future__ import annotations

import torch
from torch import nn


def _dense(n_in: int, n_out: int, batch_norm: bool, dropout: float) -> list[nn.Module]:
    layers: list[nn.Module] = [nn.Linear(n_in, n_out)]
    if batch_norm:
        bn = nn.BatchNorm1d(n_out)
        nn.init.uniform_(bn.weight, 0.0, 1.0)  # the reference initialises BN weights U(0, 1)
        nn.init.zeros_(bn.bias)
        layers.append(bn)
    layers.append(nn.PReLU())  # one shared slope, init 0.25
    if dropout > 0:
        layers.append(nn.Dropout(dropout))
    return layers


class MLP(nn.Module):
    """Linear(in->H)+BN+PReLU+Dropout, then ``num_blocks`` x 2 x [Linear(H->H)+BN+PReLU+Dropout], then Linear(H->out).

    With ``num_blocks=2`` this is an input layer, 4 hidden layers and an output layer: the
    supplement's "L (here 5) dense layers each preceded by BN, PReLU and dropout".
    Works on ``(N, in)``; other leading shapes are flattened for BatchNorm.
    """

    def __init__(self, n_in: int, n_out: int, hidden: int = 512, num_blocks: int = 2,
                 dropout: float = 0.0, batch_norm: bool = True):
        super().__init__()
        layers = _dense(n_in, hidden, batch_norm, dropout)
        for _ in range(2 * num_blocks):
            layers += _dense(hidden, hidden, batch_norm, dropout)
        layers.append(nn.Linear(hidden, n_out))
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        lead = x.shape[:-1]
        return self.net(x.reshape(-1, x.shape[-1])).reshape(lead + (-1,))


class ResidualBlock(nn.Module):
    """``y = ReLU(Linear(x) + x)`` (the ResNet baseline's block)."""

    def __init__(self, hidden: int):
        super().__init__()
        self.linear = nn.Linear(hidden, hidden)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.linear(x) + x)
