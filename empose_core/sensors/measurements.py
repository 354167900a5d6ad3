"""The tracker measurement container that flows from sensors (real or virtual) to the models.

Frames: positions and rotations are in the EM source / world frame of the data, which inside the
core is the SMPL y-up frame. Rotation matrices have the sensor's axes as columns (x = tangent,
y = bitangent, z = surface normal for virtual sensors). Missing sensors are carried by ``mask``;
the values under a False mask entry are meaningless (zero-filled by convention) and never used.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from empose_core.errors import InputError


@dataclass(frozen=True)
class SensorMeasurements:
    """A stream (or batch of streams) of 6-DoF sensor readings.

    Attributes:
        positions: ``(..., T, S, 3)`` metres.
        rotations: ``(..., T, S, 3, 3)`` rotation matrices, columns = sensor axes in world coordinates.
        mask: ``(..., T, S)`` bool, True = the sensor delivered a valid reading in that frame.
        names: the S sensor names, in the order of the S axis.
    """

    positions: torch.Tensor
    rotations: torch.Tensor
    mask: torch.Tensor
    names: tuple[str, ...]

    def __post_init__(self) -> None:
        p, r, m = self.positions, self.rotations, self.mask
        if p.shape[-1:] != (3,) or p.dim() < 3:
            raise InputError(f"sensor positions must have shape (..., T, S, 3), got {tuple(p.shape)}")
        if r.shape != p.shape[:-1] + (3, 3):
            raise InputError(
                f"sensor rotations must have shape {tuple(p.shape[:-1]) + (3, 3)} to match positions "
                f"{tuple(p.shape)}, got {tuple(r.shape)}")
        if m.shape != p.shape[:-1]:
            raise InputError(f"sensor mask must have shape {tuple(p.shape[:-1])}, got {tuple(m.shape)}")
        if m.dtype != torch.bool:
            raise InputError(f"sensor mask must be bool, got {m.dtype}")
        if len(self.names) != p.shape[-2]:
            raise InputError(f"{len(self.names)} sensor names for {p.shape[-2]} sensors")

    @property
    def num_frames(self) -> int:
        return self.positions.shape[-3]

    @property
    def num_sensors(self) -> int:
        return self.positions.shape[-2]

    def select(self, names: tuple[str, ...] | list[str]) -> "SensorMeasurements":
        """The same stream restricted (and reordered) to ``names``; unknown names raise InputError."""
        missing = [n for n in names if n not in self.names]
        if missing:
            raise InputError(f"sensors {missing} not in this stream (it has {list(self.names)})")
        idx = torch.tensor([self.names.index(n) for n in names], dtype=torch.long,
                           device=self.positions.device)
        return SensorMeasurements(self.positions.index_select(-2, idx),
                                  self.rotations.index_select(-3, idx),
                                  self.mask.index_select(-1, idx), tuple(names))

    def frames(self, start: int, stop: int) -> "SensorMeasurements":
        """Frames ``[start, stop)`` along the time axis."""
        return replace(self, positions=self.positions[..., start:stop, :, :],
                       rotations=self.rotations[..., start:stop, :, :, :],
                       mask=self.mask[..., start:stop, :])

    def zero_filled(self) -> "SensorMeasurements":
        """Copy with positions and rotations set to zero wherever the mask is False."""
        m = self.mask
        return replace(self, positions=self.positions * m[..., None],
                       rotations=self.rotations * m[..., None, None])

    def check_finite(self, what: str = "sensor measurements") -> None:
        """Raise InputError if a valid (masked-in) reading holds NaN or inf."""
        m = self.mask
        bad_p = ~torch.isfinite(self.positions).all(-1) & m
        bad_r = ~torch.isfinite(self.rotations).flatten(-2).all(-1) & m
        n = int((bad_p | bad_r).sum())
        if n:
            raise InputError(f"{what}: {n} valid sensor readings contain NaN or inf")
