"""The network input vector (reference-spec 4) built from normalised sensor measurements."""
from __future__ import annotations

import torch


def input_size(num_sensors: int, use_positions: bool = True, use_orientations: bool = True,
               use_mask: bool = False) -> int:
    """Width D of the per-frame input: 3M (positions) + 9M (orientations) [+ M mask entries]."""
    return num_sensors * (3 * use_positions + 9 * use_orientations + 1 * use_mask)


def build_features(positions: torch.Tensor, rotations: torch.Tensor, mask: torch.Tensor,
                   use_positions: bool = True, use_orientations: bool = True,
                   use_mask: bool = False) -> torch.Tensor:
    """x = [P (3M) | O (9M) | m (M)]: positions block first, then the rotation matrices flattened
    row-major (R00, R01, ..., R22), both sensor-major, then (optionally) the validity mask as 0/1.

    Missing sensors are zero-filled (as in the reference); with ``use_mask`` the network is also
    told explicitly which sensors are missing, so a missing sensor is never confused with a
    sensor at the origin.

    Args:
        positions: ``(..., M, 3)`` metres, already normalised.
        rotations: ``(..., M, 3, 3)``.
        mask: ``(..., M)`` bool.
    Returns:
        ``(..., D)`` with D = :func:`input_size`.
    """
    m = mask.to(positions.dtype)
    parts = []
    if use_positions:
        parts.append((positions * m[..., None]).flatten(-2))
    if use_orientations:
        parts.append((rotations * m[..., None, None]).flatten(-3))
    if use_mask:
        parts.append(m)
    return torch.cat(parts, dim=-1)
