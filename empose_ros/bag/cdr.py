"""Fast CDR for bags: decoding ``TrackerArray`` / ``BodyEstimate`` and batched encoding of the outputs.

rosbags (de)serializes a 12-sensor ``TrackerArray`` in about 40 / 200 microseconds in Python, which is
most of the time budget of an offline evaluation. This module reads and writes the same bytes
(little-endian CDR, XCDR1 as ROS 2 uses it: encapsulation header ``00 01 00 00``, every primitive aligned
to its size counted from the end of the header, 8 for 64-bit values; a sequence is a ``uint32`` count
followed by its elements, aligned only when there is one; a string is a ``uint32`` length including the
terminating NUL, then the bytes) directly:

* :func:`decode_tracker_array` / :func:`decode_body_estimate` - one message -> plain numpy values,
  for the ``empose_msgs`` definitions of this repository (the caller checks the bag's definition first);
  big-endian data (header ``00 00``) is refused with :class:`CdrError` (the caller falls back to rosbags);
* :class:`CdrBuilder` - builds one message field by field and can mark numeric fields as *slots*;
  :class:`Template` then fills the slots for many messages at once with numpy (one row of bytes per
  message), for messages whose layout (strings, sequence lengths) is the same in every frame.

The tests check every path byte for byte against rosbags' ``serialize_cdr`` / ``deserialize_cdr``.
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

NS_PER_S = 1_000_000_000
HEADER_LE = b"\x00\x01\x00\x00"

_U32 = struct.Struct("<I")
_I32U32 = struct.Struct("<iI")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_POSE = struct.Struct("<7d")
_3D = struct.Struct("<3d")
_4D = struct.Struct("<4d")


class CdrError(ValueError):
    """The bytes are not a (little-endian) CDR message of the expected layout."""


# ----------------------------------------------------------------------------------------------------------
# decoding


class CdrReader:
    """Sequential little-endian CDR reading (offsets relative to the end of the 4-byte header)."""

    __slots__ = ("data", "pos", "end", "marks")

    def __init__(self, data: bytes | memoryview, marks: list | None = None) -> None:
        data = bytes(data)
        if len(data) < 4 or data[0] != 0:
            raise CdrError(f"{len(data)} bytes: no CDR encapsulation header")
        if data[1] != 1:
            raise CdrError("big-endian CDR (header 00 00) is not handled by the fast path")
        self.data = data
        self.pos = 4
        self.end = len(data)
        self.marks = marks  # when a list: (name, offset, dtype, count) of every marked numeric read

    def _mark(self, name: str | None, fmt: str, count: int) -> None:
        if self.marks is not None and name is not None:
            self.marks.append((name, self.pos, fmt, count))

    def _align(self, n: int) -> None:
        self.pos += (-(self.pos - 4)) % n

    def _need(self, n: int) -> None:
        if self.pos + n > self.end:
            raise CdrError(f"message ends at byte {self.end}, needed {self.pos + n} (truncated or another layout)")

    def u32(self) -> int:
        self._align(4)
        self._need(4)
        v = _U32.unpack_from(self.data, self.pos)[0]
        self.pos += 4
        return v

    def stamp_ns(self, mark: str | None = None) -> int:
        self._align(4)
        self._need(8)
        self._mark(mark and mark + ".sec", "<i4", 1)
        if self.marks is not None and mark is not None:
            self.marks.append((mark + ".nsec", self.pos + 4, "<u4", 1))
        sec, nsec = _I32U32.unpack_from(self.data, self.pos)
        self.pos += 8
        return sec * NS_PER_S + nsec

    def u64(self, mark: str | None = None) -> int:
        self._align(8)
        self._need(8)
        self._mark(mark, "<u8", 1)
        v = _U64.unpack_from(self.data, self.pos)[0]
        self.pos += 8
        return v

    def f32(self, mark: str | None = None) -> float:
        self._align(4)
        self._need(4)
        self._mark(mark, "<f4", 1)
        v = _F32.unpack_from(self.data, self.pos)[0]
        self.pos += 4
        return v

    def boolean(self, mark: str | None = None) -> bool:
        self._need(1)
        self._mark(mark, "u1", 1)
        v = self.data[self.pos]
        self.pos += 1
        if v > 1:
            raise CdrError(f"bool byte {v} at {self.pos - 1}")
        return bool(v)

    def string(self) -> str:
        n = self.u32()
        if n == 0:
            return ""
        self._need(n)
        raw = self.data[self.pos:self.pos + n - 1]
        self.pos += n
        try:
            return raw.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise CdrError(f"string at {self.pos - n}: not UTF-8 ({exc})") from None

    def strings(self) -> tuple[str, ...]:
        return tuple(self.string() for _ in range(self.count(4)))

    def count(self, min_element_size: int) -> int:
        n = self.u32()
        if n * min_element_size > self.end - self.pos:
            raise CdrError(f"sequence of {n} elements does not fit the remaining {self.end - self.pos} bytes")
        return n

    def doubles(self, n: int, mark: str | None = None) -> np.ndarray:
        if n == 0:
            return np.zeros(0, np.float64)
        self._align(8)
        self._need(8 * n)
        self._mark(mark, "<f8", n)
        v = np.frombuffer(self.data, "<f8", n, self.pos).astype(np.float64)
        self.pos += 8 * n
        return v

    def floats_seq(self, mark: str | None = None) -> np.ndarray:
        n = self.count(4)
        if n == 0:
            return np.zeros(0, np.float32)
        self._align(4)
        self._need(4 * n)
        self._mark(mark, "<f4", n)
        v = np.frombuffer(self.data, "<f4", n, self.pos).astype(np.float32)
        self.pos += 4 * n
        return v

    def bools_seq(self, mark: str | None = None) -> np.ndarray:
        n = self.count(1)
        self._need(n)
        if n:
            self._mark(mark, "u1", n)
        v = np.frombuffer(self.data, np.uint8, n, self.pos)
        self.pos += n
        if n and v.max() > 1:
            raise CdrError("bool sequence with a value other than 0 or 1")
        return v.astype(bool)

    def finish(self) -> None:
        """The message must end here (up to 3 bytes of DDS padding)."""
        if self.end - self.pos > 3:
            raise CdrError(f"{self.end - self.pos} bytes left after the message (another definition?)")


@dataclass
class TrackerRow:
    """One decoded ``TrackerArray`` (positions metres, quaternions (x, y, z, w), stamps integer ns)."""

    stamp_ns: int
    frame_id: str
    frame: int
    names: tuple[str, ...]
    positions: np.ndarray      # (S, 3) float64
    quaternions: np.ndarray    # (S, 4) float64
    valid: np.ndarray          # (S,) bool
    sensor_stamps_ns: np.ndarray  # (S,) int64
    pose_frame_ids: tuple[str, ...]
    quality: np.ndarray        # (S,) or (0,) float32


def decode_tracker_array(data: bytes | memoryview, marks: list | None = None) -> TrackerRow:
    """Decode an ``empose_msgs/msg/TrackerArray`` (this repository's definition).

    Args:
        data: the CDR bytes.
        marks: if a list, the numeric fields' positions are appended to it (:func:`decode_tracker_arrays`).

    Raises:
        CdrError: big-endian, truncated, or bytes that do not follow the definition.
    """
    r = CdrReader(data, marks)
    stamp = r.stamp_ns("stamp")
    frame_id = r.string()
    frame = r.u64("frame")
    names = r.strings()
    n = r.count(12)
    pos = np.empty((n, 3))
    quat = np.empty((n, 4))
    stamps = np.empty(n, np.int64)
    fids = []
    d = r.data
    for i in range(n):
        stamps[i] = r.stamp_ns(f"s{i}")
        fids.append(r.string())
        r._align(8)
        r._need(56)
        r._mark(f"p{i}", "<f8", 7)
        v = _POSE.unpack_from(d, r.pos)
        r.pos += 56
        pos[i] = v[:3]
        quat[i] = v[3:]
    valid = r.bools_seq("valid")
    quality = r.floats_seq("quality")
    r.finish()
    return TrackerRow(stamp, frame_id, frame, names, pos, quat, valid, stamps, tuple(fids), quality)


class _Layout:
    """The numeric fields of one message layout, found by decoding its first message with marks."""

    def __init__(self, marks: list, length: int) -> None:
        self.slots = {name: (off, fmt, cnt) for name, off, fmt, cnt in marks}
        self.const = np.ones(length, dtype=bool)
        for off, fmt, cnt in self.slots.values():
            self.const[off:off + np.dtype(fmt).itemsize * cnt] = False

    def rows(self, arr: np.ndarray) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """(rows whose constant bytes equal row 0's, {slot: (k, count) values})."""
        ok = (arr[:, self.const] == arr[0, self.const]).all(axis=1)
        vals = {}
        for name, (off, fmt, cnt) in self.slots.items():
            size = np.dtype(fmt).itemsize
            vals[name] = np.ascontiguousarray(arr[:, off:off + size * cnt]).view(fmt).reshape(len(arr), cnt)
            if fmt == "u1":
                ok &= (vals[name] <= 1).all(axis=1)
        return ok, vals


def _stamps(vals: dict[str, np.ndarray], key: str) -> np.ndarray:
    return vals[key + ".sec"][:, 0].astype(np.int64) * NS_PER_S + vals[key + ".nsec"][:, 0].astype(np.int64)


def _batch(raws: Sequence[bytes], decode: Any, assemble: Any, min_group: int = 8) -> list:
    """Decode many messages: per byte length, the first one with marks, the others vectorised from its layout
    when their constant bytes (strings, counts, padding) are the same; the rest one by one. Entries that do
    not decode are the :class:`CdrError` instead of a row."""
    out: list = [None] * len(raws)
    groups: dict[int, list[int]] = {}
    for i, raw in enumerate(raws):
        groups.setdefault(len(raw), []).append(i)
    for length, idx in groups.items():
        rest = idx
        if len(idx) >= min_group:
            marks: list = []
            try:
                first = decode(raws[idx[0]], marks)
            except CdrError:
                first = None
            if first is not None:
                arr = np.frombuffer(b"".join(raws[i] for i in idx), dtype=np.uint8).reshape(len(idx), length)
                ok, vals = _Layout(marks, length).rows(arr)
                for j in np.flatnonzero(ok):
                    out[idx[j]] = assemble(first, vals, int(j))
                rest = [idx[j] for j in np.flatnonzero(~ok)]
        for i in rest:
            try:
                out[i] = decode(raws[i])
            except CdrError as exc:
                out[i] = exc
    return out


def decode_tracker_arrays(raws: Sequence[bytes]) -> list:
    """:func:`decode_tracker_array` of many messages (each entry a :class:`TrackerRow` or a :class:`CdrError`),
    vectorised over messages of one layout (the same sensor names and counts), about 30x faster."""
    cache: dict[int, dict[str, np.ndarray]] = {}

    def assemble(first: TrackerRow, vals: dict[str, np.ndarray], j: int) -> TrackerRow:
        key = id(vals)
        if key not in cache:
            s = len(first.names)
            poses = np.stack([vals[f"p{i}"] for i in range(s)], axis=1) if s else np.zeros((len(vals["frame"]), 0, 7))
            cache.clear()
            cache[key] = {"stamp": _stamps(vals, "stamp"), "frame": vals["frame"][:, 0],
                          "poses": poses,
                          "sstamps": np.stack([_stamps(vals, f"s{i}") for i in range(s)], 1) if s else
                          np.zeros((len(poses), 0), np.int64),
                          "valid": vals["valid"].astype(bool) if "valid" in vals else np.zeros((len(poses), 0), bool),
                          "quality": vals["quality"].astype(np.float32) if "quality" in vals else None}
        c = cache[key]
        q = c["quality"][j] if c["quality"] is not None else np.zeros(0, np.float32)
        return TrackerRow(int(c["stamp"][j]), first.frame_id, int(c["frame"][j]), first.names,
                          c["poses"][j, :, :3].copy(), c["poses"][j, :, 3:].copy(), c["valid"][j].copy(),
                          c["sstamps"][j].copy(), first.pose_frame_ids, q.copy())

    return _batch(raws, decode_tracker_array, assemble)


@dataclass
class EstimateRow:
    """One decoded ``BodyEstimate`` (the fields bag evaluation uses)."""

    stamp_ns: int
    frame_id: str
    model: str
    betas: np.ndarray            # (K,) float32
    root_orientation: np.ndarray  # (4,) float64 (x, y, z, w)
    body_pose: np.ndarray        # (63,) or (0,) float32 axis-angle
    root_translation: np.ndarray  # (3,) float64
    joint_names: tuple[str, ...]
    joint_positions: np.ndarray  # (J, 3) float64
    valid: bool
    invalid_reason: str
    confidence: float
    estimator: str
    latency_ns: int
    frame: int


def decode_body_estimate(data: bytes | memoryview, marks: list | None = None) -> EstimateRow:
    """Decode an ``empose_msgs/msg/BodyEstimate`` (this repository's definition).

    Raises:
        CdrError: big-endian, truncated, or bytes that do not follow the definition.
    """
    r = CdrReader(data, marks)
    stamp = r.stamp_ns("stamp")
    frame_id = r.string()
    model = r.string()
    betas = r.floats_seq("betas")
    root_q = r.doubles(4, "q")
    body_pose = r.floats_seq("pose")
    trans = r.doubles(3, "t")
    names = r.strings()
    nj = r.count(24)
    joints = r.doubles(3 * nj, "j").reshape(nj, 3)
    valid = r.boolean("valid")
    reason = r.string()
    conf = r.f32("c")
    estimator = r.string()
    latency = r.stamp_ns("l")
    frame = r.u64("frame")
    r.finish()
    return EstimateRow(stamp, frame_id, model, betas, root_q, body_pose, trans, names, joints, valid, reason, conf,
                       estimator, latency, frame)


def decode_body_estimates(raws: Sequence[bytes]) -> list:
    """:func:`decode_body_estimate` of many messages (each entry an :class:`EstimateRow` or a :class:`CdrError`),
    vectorised over messages of one layout."""
    cache: dict[int, dict[str, np.ndarray]] = {}

    def assemble(first: EstimateRow, vals: dict[str, np.ndarray], j: int) -> EstimateRow:
        key = id(vals)
        if key not in cache:
            cache.clear()
            cache[key] = {"stamp": _stamps(vals, "stamp"), "lat": _stamps(vals, "l")}
        c = cache[key]
        get = lambda k, dt, shape: vals[k][j].astype(dt).reshape(shape) if k in vals else np.zeros(shape, dt)  # noqa
        return EstimateRow(int(c["stamp"][j]), first.frame_id, first.model, get("betas", np.float32, (-1,)),
                           vals["q"][j].astype(np.float64), get("pose", np.float32, (-1,)),
                           vals["t"][j].astype(np.float64), first.joint_names,
                           get("j", np.float64, (-1, 3)) if "j" in vals else np.zeros((0, 3)),
                           bool(vals["valid"][j, 0]), first.invalid_reason, float(vals["c"][j, 0]), first.estimator,
                           int(c["lat"][j]), int(vals["frame"][j, 0]))

    return _batch(raws, decode_body_estimate, assemble)


# ----------------------------------------------------------------------------------------------------------
# encoding


class CdrBuilder:
    """Builds one little-endian CDR message; numeric fields may be recorded as named slots.

    A slot remembers ``(offset, dtype, count)`` in the finished bytes, so that :class:`Template` can write
    new values there for many messages at once. Methods return ``self`` so calls chain.
    """

    def __init__(self) -> None:
        self.buf = bytearray(HEADER_LE)
        self.slots: dict[str, tuple[int, str, int]] = {}

    def _align(self, n: int) -> None:
        pad = (-(len(self.buf) - 4)) % n
        if pad:
            self.buf += bytes(pad)

    def _put(self, fmt: str, size: int, values: Any, slot: str | None, count: int = 1) -> "CdrBuilder":
        self._align(size)
        if slot is not None:
            if slot in self.slots:
                raise ValueError(f"slot {slot!r} used twice")
            self.slots[slot] = (len(self.buf), fmt, count)
        arr = np.asarray(values, dtype=fmt).reshape(count)
        self.buf += arr.tobytes()
        return self

    def stamp(self, ns: int = 0, slot: str | None = None) -> "CdrBuilder":
        """``builtin_interfaces/Time`` or ``Duration`` (int32 sec, uint32 nanosec) of integer ns; slot
        names ``<slot>.sec`` and ``<slot>.nsec``."""
        ns = int(ns)
        self._put("<i4", 4, ns // NS_PER_S, None if slot is None else slot + ".sec")
        return self._put("<u4", 4, ns % NS_PER_S, None if slot is None else slot + ".nsec")

    def u32(self, v: int = 0, slot: str | None = None) -> "CdrBuilder":
        return self._put("<u4", 4, v, slot)

    def i32(self, v: int = 0, slot: str | None = None) -> "CdrBuilder":
        return self._put("<i4", 4, v, slot)

    def u64(self, v: int = 0, slot: str | None = None) -> "CdrBuilder":
        return self._put("<u8", 8, v, slot)

    def f32(self, v: float = 0.0, slot: str | None = None) -> "CdrBuilder":
        return self._put("<f4", 4, v, slot)

    def boolean(self, v: bool = False, slot: str | None = None) -> "CdrBuilder":
        return self._put("u1", 1, int(bool(v)), slot)

    def f64s(self, values: Any, slot: str | None = None) -> "CdrBuilder":
        """Fixed-size doubles (struct fields, e.g. a Point's x, y, z) - no count."""
        a = np.asarray(values, dtype=np.float64).reshape(-1)
        if a.size == 0:
            return self
        return self._put("<f8", 8, a, slot, a.size)

    def string(self, s: str) -> "CdrBuilder":
        b = s.encode("utf-8") + b"\0"
        self._align(4)
        self.buf += _U32.pack(len(b)) + b
        return self

    def strings(self, items: Sequence[str]) -> "CdrBuilder":
        self.u32(len(items))
        for s in items:
            self.string(s)
        return self

    def seq_f64(self, values: Any, slot: str | None = None) -> "CdrBuilder":
        a = np.asarray(values, dtype=np.float64).reshape(-1)
        self.u32(a.size)
        return self._put("<f8", 8, a, slot, a.size) if a.size else self

    def seq_f32(self, values: Any, slot: str | None = None) -> "CdrBuilder":
        a = np.asarray(values, dtype=np.float32).reshape(-1)
        self.u32(a.size)
        return self._put("<f4", 4, a, slot, a.size) if a.size else self

    def seq_u8(self, values: Any) -> "CdrBuilder":
        a = np.asarray(values, dtype=np.uint8).reshape(-1)
        self.u32(a.size)
        self.buf += a.tobytes()
        return self

    def header(self, stamp_ns: int, frame_id: str, slot: str | None = None) -> "CdrBuilder":
        return self.stamp(stamp_ns, slot).string(frame_id)

    def pose(self, position: Any, orientation: Any, slot: str | None = None) -> "CdrBuilder":
        """``geometry_msgs/Pose`` (or a Transform: translation then rotation); slot ``<slot>`` = 7 doubles."""
        return self.f64s(np.concatenate([np.asarray(position, float).reshape(3),
                                         np.asarray(orientation, float).reshape(4)]), slot)

    def bytes(self) -> bytes:
        return bytes(self.buf)


class Template:
    """Many messages of one layout: the bytes of a :class:`CdrBuilder` with its slots filled per message.

    ``Template(builder).fill(n, {slot: values})`` returns ``n`` messages; ``values`` has shape ``(n,)`` or
    ``(n, count)`` (cast to the slot's dtype); slots without values keep the builder's value.
    """

    def __init__(self, builder: CdrBuilder) -> None:
        self.base = np.frombuffer(builder.bytes(), dtype=np.uint8)
        self.slots = dict(builder.slots)

    def fill(self, n: int, values: dict[str, Any]) -> list[bytes]:
        if n == 0:
            return []
        buf = np.tile(self.base, (n, 1))
        for name, v in values.items():
            off, fmt, count = self.slots[name]
            size = np.dtype(fmt).itemsize
            view = buf[:, off:off + size * count].view(fmt)
            view[:] = np.asarray(v).reshape(n, count)
        return [row.tobytes() for row in buf]


def split_stamps(stamps_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(sec int32, nanosec uint32)`` arrays of integer-ns stamps (>= 0)."""
    s = np.asarray(stamps_ns, dtype=np.int64)
    return (s // NS_PER_S).astype(np.int32), (s % NS_PER_S).astype(np.uint32)
