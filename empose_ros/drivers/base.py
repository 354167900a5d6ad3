"""The tracker driver plug-in interface of the sensor node.

A driver turns a tracker (hardware, simulator, file) into :class:`DriverFrame` objects. The sensor node
(:class:`~empose_ros.sensor_node.SensorNode`) calls, from its single executor thread:

1. ``info = driver.open()`` once: sensor names, nominal rate, and whether the node paces the reads;
2. ``driver.read_frame()`` from a timer:

   * ``info.paced`` True (simulator, file playback): once per tick at the publishing rate; every call
     returns the next frame (the driver never waits);
   * ``info.paced`` False (hardware): the node polls at twice the nominal rate and calls
     ``read_frame()`` until it returns None, publishing every frame; the call must not block longer
     than a few milliseconds (read a device buffer / a queue filled by the driver's own thread);

   raising :class:`EndOfStream` ends the stream (the node logs it and stops publishing);
3. ``driver.close()`` at shutdown (also after a failed ``open``).

Frames and units of a :class:`DriverFrame`: positions in metres and orientations as unit quaternions
(x, y, z, w) of every sensor, in the EM source frame expressed in **SMPL axes** (x = left of a subject
at heading 0, y up, z forward), which is what the estimator expects (``TrackerArray.header.frame_id``,
parameter ``frame_id`` of the node, default ``em_source_smpl``). A device with other axes (e.g. a
Polhemus source with z down) rotates its readings into this frame inside the driver.

Writing a plug-in: subclass :class:`TrackerDriver` in any importable module, accept your settings as
constructor keyword arguments, and start the node with ``source:=driver driver:=my_pkg.my_mod:MyDriver
driver_config:='{port: /dev/ttyUSB0}'`` (``driver_config`` is a YAML mapping of keyword arguments).
"""
from __future__ import annotations

import abc
import importlib
from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np
import torch

from empose_core.errors import InputError


class EndOfStream(Exception):
    """Raised by :meth:`TrackerDriver.read_frame` when the source has no more frames."""


@dataclass(frozen=True)
class DriverInfo:
    """What a driver reports when opened.

    Attributes:
        names: the S sensor names (``empose_core.sensors.SENSOR_NAMES`` or aliases), in frame order.
        rate_hz: nominal frame rate (Hz).
        paced: True if the node's timer sets the pace (one ``read_frame`` per published frame); False if
            the device does (the node polls and drains).
        description: one line for logs and diagnostics (e.g. ``'simulator: arms, walking at 120 Hz'``).
    """

    names: tuple[str, ...]
    rate_hz: float
    paced: bool
    description: str = ""

    def __post_init__(self) -> None:
        if not (isinstance(self.rate_hz, (int, float)) and np.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise InputError(f"DriverInfo.rate_hz: expected a positive rate in Hz, got {self.rate_hz!r}")
        if not self.names:
            raise InputError("DriverInfo.names: a driver must report at least one sensor")


@dataclass
class DriverFrame:
    """One synchronised tracker frame.

    Attributes:
        positions: ``(S, 3)`` float64 metres (EM source frame, SMPL axes).
        quaternions: ``(S, 4)`` float64 unit quaternions (x, y, z, w).
        valid: ``(S,)`` bool; the pose of an invalid sensor is ignored.
        stamp_ns: capture time on the ROS clock (integer ns); None = the node stamps it on reception.
        frame: the device frame counter; None = the node counts frames itself.
        quality: ``(S,)`` float in [0, 1] per sensor (NaN = unknown) or None.
    """

    positions: np.ndarray
    quaternions: np.ndarray
    valid: np.ndarray
    stamp_ns: int | None = None
    frame: int | None = None
    quality: np.ndarray | None = None


class TrackerDriver(abc.ABC):
    """A source of tracker frames (module docstring). Use as a context manager or call open/close."""

    @abc.abstractmethod
    def open(self) -> DriverInfo:
        """Connect / load; return the sensor names and rate. Raises an EmposeError for user mistakes."""

    @abc.abstractmethod
    def read_frame(self) -> DriverFrame | None:
        """The next frame, or None if none is available yet (unpaced drivers). Raises EndOfStream at the end."""

    def close(self) -> None:  # noqa: B027 - optional
        """Release the device / threads (idempotent)."""

    def __enter__(self) -> "TrackerDriver":
        self.open()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def load_driver(spec: str, config: Mapping[str, Any] | None = None) -> TrackerDriver:
    """Instantiate a plug-in from ``'package.module:ClassName'`` with ``config`` as keyword arguments.

    Raises:
        InputError: malformed spec, the module or class cannot be found, it is not a TrackerDriver, or the
            constructor rejects the configuration.
    """
    if not isinstance(spec, str) or spec.count(":") != 1:
        raise InputError(f"driver {spec!r}: expected 'package.module:ClassName'")
    mod_name, cls_name = spec.split(":")
    try:
        module = importlib.import_module(mod_name)
    except ImportError as exc:
        raise InputError(f"driver {spec!r}: cannot import module {mod_name!r} ({exc})") from None
    cls = getattr(module, cls_name, None)
    if not (isinstance(cls, type) and issubclass(cls, TrackerDriver)):
        raise InputError(f"driver {spec!r}: {cls_name!r} is not a TrackerDriver subclass in {mod_name}")
    try:
        return cls(**dict(config or {}))
    except TypeError as exc:
        raise InputError(f"driver {spec!r}: bad driver_config ({exc})") from None


# ----------------------------------------------------------------------------------------------------------
# helpers shared by the built-in drivers


def resample_stream(positions: torch.Tensor, quaternions: torch.Tensor, valid: torch.Tensor, fps_in: float,
                    fps_out: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a sensor stream to another rate.

    Args:
        positions: ``(T, S, 3)`` metres; quaternions: ``(T, S, 4)`` (x, y, z, w); valid: ``(T, S)`` bool.
        fps_in, fps_out: rates in Hz.

    Returns:
        numpy ``(T', S, 3)`` float64, ``(T', S, 4)`` float64, ``(T', S)`` bool with
        ``T' = floor((T - 1) * fps_out / fps_in) + 1``: positions linear, orientations slerp between the
        two neighbouring input frames; a sensor is valid only if both neighbours are.
    """
    from empose_core.rotations import quaternion_sign_continuity, quaternion_slerp

    p = positions.double()
    q = quaternion_sign_continuity(quaternions.double(), dim=0)
    v = valid.bool()
    t_in = p.shape[0]
    if t_in == 0:
        raise InputError("resample_stream: empty stream")
    if abs(fps_in - fps_out) < 1e-9 or t_in == 1:
        return p.numpy().copy(), q.numpy().copy(), v.numpy().copy()
    n_out = int(np.floor((t_in - 1) * fps_out / fps_in + 1e-9)) + 1
    x = torch.arange(n_out, dtype=torch.float64) * (fps_in / fps_out)
    i0 = x.floor().long().clamp(max=t_in - 1)
    i1 = (i0 + 1).clamp(max=t_in - 1)
    w = (x - i0.double())[:, None]
    pos = p[i0] * (1 - w[..., None]) + p[i1] * w[..., None]
    quat = quaternion_slerp(q[i0], q[i1], w.expand(-1, q.shape[1]))
    ok = v[i0] & (v[i1] | (w[:, 0] < 1e-9)[:, None])
    return pos.numpy(), quat.numpy(), ok.numpy()
