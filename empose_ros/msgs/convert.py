"""Plain-Python data <-> ROS 2 messages (rosbags objects) <-> CDR bytes, without rclpy.

Every message type the empose nodes publish has a small dataclass here holding numpy arrays, a
``*_msg(data)`` function building the rosbags message and a ``*_from_msg(msg)`` function going back;
:func:`to_msg` / :func:`from_msg` dispatch on the dataclass / the message's ``__msgtype__``.
:func:`serialize` / :func:`deserialize` produce / read the CDR bytes that ROS 2 puts on the wire and in
bags (little-endian, encapsulation header ``00 01 00 00``, the same bytes as rmw and cyclonedds).

ROS-side conventions (REP-103): metres, radians, stamps as ``builtin_interfaces/Time`` (int32 sec,
uint32 nanosec; here always integer nanoseconds ``*_ns``), quaternions (x, y, z, w). Frames are whatever
``frame_id`` names; this module does no frame conversion (SMPL y-up -> REP-103 z-up is a published
static transform, not a conversion here).

Canonicalisation (so that data -> message -> bytes -> message -> data is exact): arrays are stored with
the message's dtype (float64 for geometry, float32 for ``float32[]`` fields), poses of invalid sensors
and the root of an estimate without pose are NaN (never a zero/identity placeholder), ``confidence`` is
rounded to float32.
"""
from __future__ import annotations

import dataclasses
import operator
from dataclasses import dataclass, field
from typing import Any, Iterable, Mapping, Sequence

import numpy as np

from empose_core.errors import InputError
from empose_ros.msgs.typestore import BODY_ESTIMATE, TRACKER_ARRAY, get_typestore
from rosbags.typesys.base import Nodetype, normalize_fieldname

NS_PER_S = 1_000_000_000
_INT32_MIN, _INT32_MAX = -(2 ** 31), 2 ** 31 - 1
_UINT64_MAX = 2 ** 64 - 1
_QUAT_TOL = 1e-3  # |q| - 1 allowed for a valid orientation (float32 devices renormalise to ~1e-7)

_JOINT_STATE = "sensor_msgs/msg/JointState"
_TF_MESSAGE = "tf2_msgs/msg/TFMessage"
_POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
_POSE_ARRAY = "geometry_msgs/msg/PoseArray"
_MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
_DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
_STRING = "std_msgs/msg/String"


def _cls(typename: str) -> Any:
    return get_typestore().types[typename]


# ----------------------------------------------------------------------------------------------------------
# value checks


def _int(value: Any, name: str, lo: int, hi: int) -> int:
    if isinstance(value, (bool, np.bool_)):
        raise InputError(f"{name}: expected an integer, got a bool")
    try:
        v = operator.index(value)
    except TypeError:
        raise InputError(f"{name}: expected an integer, got {type(value).__name__} {value!r}") from None
    if not lo <= v <= hi:
        raise InputError(f"{name}: {v} is out of range [{lo}, {hi}]")
    return v


def _str(value: Any, name: str) -> str:
    if not isinstance(value, str):
        raise InputError(f"{name}: expected a string, got {type(value).__name__}")
    return value


def _names(value: Any, name: str, unique: bool = True) -> tuple[str, ...]:
    if isinstance(value, str):
        raise InputError(f"{name}: expected a sequence of strings, got one string {value!r}")
    out = tuple(_str(v, f"{name}[{i}]") for i, v in enumerate(value))
    if unique and len(set(out)) != len(out):
        dup = sorted({n for n in out if out.count(n) > 1})
        raise InputError(f"{name}: duplicate names {dup}")
    return out


def _array(value: Any, name: str, dtype: Any, shape: tuple[int | None, ...]) -> np.ndarray:
    """Copy of ``value`` as a C-contiguous ``dtype`` array; ``None`` in ``shape`` = any length."""
    try:
        a = np.array(value, dtype=dtype, copy=True)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: cannot be read as {np.dtype(dtype).name} array ({exc})") from None
    if a.ndim == 1 and a.size == 0 and len(shape) == 2 and shape[0] is None:
        a = a.reshape(0, shape[1])  # [] for an empty (N, 3) list
    if a.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, a.shape)):
        want = "(" + ", ".join("N" if s is None else str(s) for s in shape) + ")"
        raise InputError(f"{name}: shape {a.shape}, expected {want}")
    return np.ascontiguousarray(a)


def _finite(a: np.ndarray, name: str, what: str = "") -> None:
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name}: NaN or infinite values{what}")


def _check_unit(q: np.ndarray, name: str) -> None:
    """``q`` (..., 4) (x, y, z, w) must be finite unit quaternions."""
    _finite(q, name)
    n = np.linalg.norm(q, axis=-1)
    bad = np.abs(n - 1.0) > _QUAT_TOL
    if np.any(bad):
        raise InputError(f"{name}: not a unit quaternion (x, y, z, w) (norm {float(n[bad].flat[0]):.6g})")


class _ArrayEq:
    """Field-wise equality for dataclasses holding numpy arrays (same dtype, shape, values; NaN == NaN)."""

    def __eq__(self, other: object) -> bool:
        if type(other) is not type(self):
            return NotImplemented
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            a, b = getattr(self, f.name), getattr(other, f.name)
            if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
                if not (isinstance(a, np.ndarray) and isinstance(b, np.ndarray)) or a.dtype != b.dtype \
                        or a.shape != b.shape or not np.array_equal(a, b, equal_nan=a.dtype.kind == "f"):
                    return False
            elif a != b:
                return False
        return True

    __hash__ = None  # type: ignore[assignment]


# ----------------------------------------------------------------------------------------------------------
# stamps and headers


def time_msg(stamp_ns: int) -> Any:
    """``builtin_interfaces/Time`` from integer nanoseconds (>= 0, sec must fit int32).

    Raises:
        InputError: not an integer, negative, or beyond 2038-01-19 (int32 seconds).
    """
    ns = _int(stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
    return _cls("builtin_interfaces/msg/Time")(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def time_to_ns(msg: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Time``."""
    return int(msg.sec) * NS_PER_S + int(msg.nanosec)


def duration_msg(duration_ns: int) -> Any:
    """``builtin_interfaces/Duration`` from integer nanoseconds (negative allowed: sec < 0, nanosec in
    [0, 1e9), as rclpy does)."""
    ns = _int(duration_ns, "duration_ns", _INT32_MIN * NS_PER_S, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
    return _cls("builtin_interfaces/msg/Duration")(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)


def duration_to_ns(msg: Any) -> int:
    """Integer nanoseconds of a ``builtin_interfaces/Duration``."""
    return int(msg.sec) * NS_PER_S + int(msg.nanosec)


def header_msg(stamp_ns: int, frame_id: str) -> Any:
    """``std_msgs/Header``."""
    return _cls("std_msgs/msg/Header")(stamp=time_msg(stamp_ns), frame_id=_str(frame_id, "frame_id"))


def _pose(position: np.ndarray, orientation: np.ndarray) -> Any:
    t = get_typestore().types
    return t["geometry_msgs/msg/Pose"](
        position=t["geometry_msgs/msg/Point"](x=float(position[0]), y=float(position[1]),
                                              z=float(position[2])),
        orientation=t["geometry_msgs/msg/Quaternion"](x=float(orientation[0]), y=float(orientation[1]),
                                                      z=float(orientation[2]), w=float(orientation[3])))


def _xyz(m: Any) -> list[float]:
    return [m.x, m.y, m.z]


def _xyzw(m: Any) -> list[float]:
    return [m.x, m.y, m.z, m.w]


# ----------------------------------------------------------------------------------------------------------
# empose_msgs/TrackerArray


@dataclass(eq=False)
class TrackerFrame(_ArrayEq):
    """One synchronised EM tracker frame (the content of ``empose_msgs/msg/TrackerArray``).

    Attributes:
        stamp_ns: capture time of the frame, integer nanoseconds on the ROS clock.
        frame_id: the EM source frame every pose is expressed in.
        frame: device frame counter (uint64).
        names: ``S`` unique sensor names.
        positions: ``(S, 3)`` float64 metres, sensor positions in ``frame_id``.
        quaternions: ``(S, 4)`` float64 (x, y, z, w), sensor orientations in ``frame_id``.
        valid: ``(S,)`` bool; positions/quaternions of invalid sensors are set to NaN here.
        sensor_stamps_ns: ``(S,)`` int64 per-sensor capture times; None = all ``stamp_ns``.
        quality: ``(S,)`` float32 in [0, 1] (NaN = unknown for that sensor), or None = unknown.

    Raises:
        InputError: wrong shapes/types, duplicate names, NaN or non-unit quaternion for a valid sensor,
            quality outside [0, 1], stamps out of the ROS Time range.
    """

    stamp_ns: int
    frame_id: str
    frame: int
    names: tuple[str, ...]
    positions: np.ndarray
    quaternions: np.ndarray
    valid: np.ndarray
    sensor_stamps_ns: np.ndarray | None = None
    quality: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.frame_id = _str(self.frame_id, "frame_id")
        self.frame = _int(self.frame, "frame", 0, _UINT64_MAX)
        self.names = _names(self.names, "names")
        s = len(self.names)
        self.positions = _array(self.positions, "positions", np.float64, (s, 3))
        self.quaternions = _array(self.quaternions, "quaternions", np.float64, (s, 4))
        valid = np.asarray(self.valid)
        if valid.dtype != np.bool_:
            raise InputError(f"valid: dtype {valid.dtype}, expected bool")
        self.valid = _array(valid, "valid", np.bool_, (s,))
        _finite(self.positions[self.valid], "positions", " for a valid sensor")
        _check_unit(self.quaternions[self.valid], "quaternions")
        self.positions[~self.valid] = np.nan
        self.quaternions[~self.valid] = np.nan
        if self.sensor_stamps_ns is None:
            self.sensor_stamps_ns = np.full(s, self.stamp_ns, dtype=np.int64)
        else:
            st = np.asarray(self.sensor_stamps_ns)
            if st.dtype.kind not in "iu":
                raise InputError(f"sensor_stamps_ns: dtype {st.dtype}, expected integer nanoseconds")
            self.sensor_stamps_ns = _array(st, "sensor_stamps_ns", np.int64, (s,))
            if np.any(self.sensor_stamps_ns < 0):
                raise InputError("sensor_stamps_ns: negative stamp")
        if self.quality is not None:
            self.quality = _array(self.quality, "quality", np.float32, (s,))
            q = self.quality[~np.isnan(self.quality)]
            if np.any((q < 0) | (q > 1)):
                raise InputError("quality: values outside [0, 1] (NaN = unknown)")


def tracker_array_msg(frame: TrackerFrame) -> Any:
    """``empose_msgs/msg/TrackerArray`` of a :class:`TrackerFrame` (each pose's frame_id = ``frame_id``)."""
    t = get_typestore().types
    poses = [t[_POSE_STAMPED](header=header_msg(int(st), frame.frame_id), pose=_pose(p, q))
             for st, p, q in zip(frame.sensor_stamps_ns, frame.positions, frame.quaternions)]
    quality = frame.quality if frame.quality is not None else np.zeros(0, dtype=np.float32)
    return t[TRACKER_ARRAY](header=header_msg(frame.stamp_ns, frame.frame_id), frame=frame.frame,
                            names=list(frame.names), poses=poses, valid=frame.valid.copy(),
                            quality=quality.copy())


def tracker_frame_from_msg(msg: Any) -> TrackerFrame:
    """:class:`TrackerFrame` of an ``empose_msgs/msg/TrackerArray``.

    Raises:
        InputError: inconsistent lengths, a pose in another frame than ``header.frame_id`` (an empty
            per-pose frame_id means ``header.frame_id``), or a value :class:`TrackerFrame` rejects.
    """
    s = len(msg.names)
    where = f"TrackerArray frame {msg.frame}"
    if len(msg.poses) != s or len(msg.valid) != s:
        raise InputError(f"{where}: {s} names, {len(msg.poses)} poses, {len(msg.valid)} valid flags; "
                         "expected equal lengths")
    if len(msg.quality) not in (0, s):
        raise InputError(f"{where}: {len(msg.quality)} quality values, expected 0 or {s}")
    fid = msg.header.frame_id
    for i, p in enumerate(msg.poses):
        if p.header.frame_id not in ("", fid):
            raise InputError(f"{where}: poses[{i}].header.frame_id {p.header.frame_id!r} differs from "
                             f"header.frame_id {fid!r}; all poses must be in the EM source frame")
    try:
        return TrackerFrame(
            stamp_ns=time_to_ns(msg.header.stamp), frame_id=fid, frame=int(msg.frame), names=tuple(msg.names),
            positions=np.array([_xyz(p.pose.position) for p in msg.poses], dtype=np.float64).reshape(s, 3),
            quaternions=np.array([_xyzw(p.pose.orientation) for p in msg.poses],
                                 dtype=np.float64).reshape(s, 4),
            valid=np.asarray(msg.valid, dtype=np.bool_),
            sensor_stamps_ns=np.array([time_to_ns(p.header.stamp) for p in msg.poses], dtype=np.int64),
            quality=np.asarray(msg.quality, dtype=np.float32) if len(msg.quality) else None)
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


# ----------------------------------------------------------------------------------------------------------
# empose_msgs/BodyEstimate

NUM_BODY_JOINTS = 21  # SMPL joints 1..21 in body_pose (the root is root_orientation)


@dataclass(eq=False)
class BodyEstimateMsgData(_ArrayEq):
    """One body estimate (the content of ``empose_msgs/msg/BodyEstimate``).

    Rotations: ``root_orientation`` is a quaternion (x, y, z, w) of the SMPL root (pelvis) frame in
    ``frame_id``; ``body_pose`` holds SMPL axis-angle vectors (radians) of joints 1..21 relative to their
    parents. Convert with ``empose_core.rotations`` (axis_angle_to_quaternion / quaternion_to_axis_angle).

    Attributes:
        stamp_ns: capture stamp of the tracker frame (integer nanoseconds).
        frame_id: frame of root_orientation, root_translation and joint_positions.
        frame: tracker frame counter (uint64).
        valid: whether the estimate may be used.
        model: body model name, e.g. "smplh".
        betas: ``(NB,)`` float32 shape coefficients (NB = 0: mean shape).
        root_orientation: ``(4,)`` float64 (x, y, z, w); NaN when invalid and not given.
        body_pose: ``(21, 3)`` float32 axis-angle radians, SMPL joint order 1..21 (``(63,)`` accepted);
            may be ``(0, 3)`` when invalid.
        root_translation: ``(3,)`` float64 metres, SMPL ``trans`` (pelvis = J_pelvis(betas) + trans);
            NaN when invalid and not given.
        joint_names: ``J`` names of joint_positions.
        joint_positions: ``(J, 3)`` float64 metres in frame_id.
        invalid_reason: non-empty exactly when ``valid`` is False.
        confidence: in [0, 1], rounded to float32.
        estimator: which path produced it ("lgd_rnn", "two_stage", ...).
        latency_ns: capture -> publish, integer nanoseconds.

    Raises:
        InputError: wrong shapes/types; for a valid estimate also NaN values, a non-unit quaternion, a
            body_pose that is not 21 x 3, or a non-empty invalid_reason; an invalid one without reason;
            confidence outside [0, 1].
    """

    stamp_ns: int
    frame_id: str
    frame: int
    valid: bool
    model: str = ""
    betas: np.ndarray = field(default_factory=lambda: np.zeros(0, np.float32))
    root_orientation: np.ndarray = field(default_factory=lambda: np.full(4, np.nan))
    body_pose: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), np.float32))
    root_translation: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    joint_names: tuple[str, ...] = ()
    joint_positions: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    invalid_reason: str = ""
    confidence: float = 0.0
    estimator: str = ""
    latency_ns: int = 0

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.frame_id = _str(self.frame_id, "frame_id")
        self.frame = _int(self.frame, "frame", 0, _UINT64_MAX)
        if not isinstance(self.valid, (bool, np.bool_)):
            raise InputError(f"valid: expected a bool, got {type(self.valid).__name__}")
        self.valid = bool(self.valid)
        self.model = _str(self.model, "model")
        self.betas = _array(self.betas, "betas", np.float32, (None,))
        self.root_orientation = _array(self.root_orientation, "root_orientation", np.float64, (4,))
        bp = np.asarray(self.body_pose)
        if bp.shape == (3 * NUM_BODY_JOINTS,):
            bp = bp.reshape(NUM_BODY_JOINTS, 3)
        self.body_pose = _array(bp, "body_pose", np.float32, (None, 3))
        self.root_translation = _array(self.root_translation, "root_translation", np.float64, (3,))
        self.joint_names = _names(self.joint_names, "joint_names")
        self.joint_positions = _array(self.joint_positions, "joint_positions", np.float64,
                                      (len(self.joint_names), 3))
        self.invalid_reason = _str(self.invalid_reason, "invalid_reason")
        self.estimator = _str(self.estimator, "estimator")
        try:
            c = float(self.confidence)
        except (TypeError, ValueError):
            raise InputError(f"confidence: expected a number, got {self.confidence!r}") from None
        if not 0.0 <= c <= 1.0:  # also rejects NaN
            raise InputError(f"confidence: {c} is outside [0, 1]")
        self.confidence = float(np.float32(c))
        self.latency_ns = _int(self.latency_ns, "latency_ns", _INT32_MIN * NS_PER_S,
                               _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        if self.valid:
            if self.invalid_reason:
                raise InputError(f"invalid_reason: {self.invalid_reason!r} given for a valid estimate")
            if self.body_pose.shape[0] != NUM_BODY_JOINTS:
                raise InputError(f"body_pose: shape {self.body_pose.shape}, expected ({NUM_BODY_JOINTS}, 3) "
                                 "axis-angle (SMPL joints 1..21) for a valid estimate")
            for name in ("betas", "body_pose", "root_translation", "joint_positions"):
                _finite(getattr(self, name), name, " in a valid estimate")
            _check_unit(self.root_orientation, "root_orientation")
        elif not self.invalid_reason:
            raise InputError("invalid_reason: empty for an invalid estimate; say why it is invalid")


def body_estimate_msg(data: BodyEstimateMsgData) -> Any:
    """``empose_msgs/msg/BodyEstimate`` of a :class:`BodyEstimateMsgData` (body_pose flattened
    joint-major)."""
    t = get_typestore().types
    point = t["geometry_msgs/msg/Point"]
    q, tr = data.root_orientation, data.root_translation
    return t[BODY_ESTIMATE](
        header=header_msg(data.stamp_ns, data.frame_id), model=data.model, betas=data.betas.copy(),
        root_orientation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                           w=float(q[3])),
        body_pose=data.body_pose.reshape(-1).copy(),
        root_translation=t["geometry_msgs/msg/Vector3"](x=float(tr[0]), y=float(tr[1]), z=float(tr[2])),
        joint_names=list(data.joint_names),
        joint_positions=[point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in data.joint_positions],
        valid=data.valid, invalid_reason=data.invalid_reason, confidence=data.confidence,
        estimator=data.estimator, latency=duration_msg(data.latency_ns), frame=data.frame)


def body_estimate_from_msg(msg: Any) -> BodyEstimateMsgData:
    """:class:`BodyEstimateMsgData` of an ``empose_msgs/msg/BodyEstimate``.

    Raises:
        InputError: body_pose length not a multiple of 3, or a value the dataclass rejects.
    """
    where = f"BodyEstimate frame {msg.frame}"
    if len(msg.body_pose) % 3:
        raise InputError(f"{where}: body_pose has {len(msg.body_pose)} values, expected 3 per joint")
    try:
        return BodyEstimateMsgData(
            stamp_ns=time_to_ns(msg.header.stamp), frame_id=msg.header.frame_id, frame=int(msg.frame),
            valid=bool(msg.valid), model=msg.model, betas=np.asarray(msg.betas, dtype=np.float32),
            root_orientation=np.array(_xyzw(msg.root_orientation), dtype=np.float64),
            body_pose=np.asarray(msg.body_pose, dtype=np.float32).reshape(-1, 3),
            root_translation=np.array(_xyz(msg.root_translation), dtype=np.float64),
            joint_names=tuple(msg.joint_names),
            joint_positions=np.array([_xyz(p) for p in msg.joint_positions],
                                     dtype=np.float64).reshape(-1, 3),
            invalid_reason=msg.invalid_reason, confidence=float(msg.confidence), estimator=msg.estimator,
            latency_ns=duration_to_ns(msg.latency))
    except InputError as exc:
        raise InputError(f"{where}: {exc}") from None


# ----------------------------------------------------------------------------------------------------------
# sensor_msgs/JointState


@dataclass(eq=False)
class JointStateData(_ArrayEq):
    """Content of ``sensor_msgs/msg/JointState``.

    Attributes:
        stamp_ns: integer nanoseconds.
        names: ``N`` unique joint names.
        position: ``(N,)`` float64 (radians for revolute, metres for prismatic joints), or ``(0,)``.
        velocity: ``(N,)`` or ``(0,)`` float64 (empty = not provided).
        effort: ``(N,)`` or ``(0,)`` float64 (empty = not provided).
        frame_id: header frame (usually empty for joint states).
    """

    stamp_ns: int
    names: tuple[str, ...]
    position: np.ndarray
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(0))
    effort: np.ndarray = field(default_factory=lambda: np.zeros(0))
    frame_id: str = ""

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.names = _names(self.names, "names")
        self.frame_id = _str(self.frame_id, "frame_id")
        n = len(self.names)
        for name in ("position", "velocity", "effort"):
            a = _array(getattr(self, name), name, np.float64, (None,))
            if a.shape[0] not in (0, n):
                raise InputError(f"{name}: {a.shape[0]} values for {n} joint names (expected {n} or 0)")
            setattr(self, name, a)


def joint_state_msg(data: JointStateData) -> Any:
    """``sensor_msgs/msg/JointState`` of a :class:`JointStateData`."""
    return _cls(_JOINT_STATE)(header=header_msg(data.stamp_ns, data.frame_id), name=list(data.names),
                              position=data.position.copy(), velocity=data.velocity.copy(),
                              effort=data.effort.copy())


def joint_state_from_msg(msg: Any) -> JointStateData:
    """:class:`JointStateData` of a ``sensor_msgs/msg/JointState``."""
    return JointStateData(stamp_ns=time_to_ns(msg.header.stamp), names=tuple(msg.name),
                          position=np.asarray(msg.position, dtype=np.float64),
                          velocity=np.asarray(msg.velocity, dtype=np.float64),
                          effort=np.asarray(msg.effort, dtype=np.float64), frame_id=msg.header.frame_id)


# ----------------------------------------------------------------------------------------------------------
# poses and transforms


@dataclass(eq=False)
class StampedPose(_ArrayEq):
    """Content of ``geometry_msgs/msg/PoseStamped``: ``position`` (3,) float64 metres and ``orientation`` (4,)
    float64 (x, y, z, w) unit quaternion, in ``frame_id`` at ``stamp_ns``.

    Raises:
        InputError: wrong shape, NaN, or a non-unit quaternion.
    """

    stamp_ns: int
    frame_id: str
    position: np.ndarray
    orientation: np.ndarray

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.frame_id = _str(self.frame_id, "frame_id")
        self.position = _array(self.position, "position", np.float64, (3,))
        _finite(self.position, "position")
        self.orientation = _array(self.orientation, "orientation", np.float64, (4,))
        _check_unit(self.orientation, "orientation")


def pose_stamped_msg(data: StampedPose) -> Any:
    """``geometry_msgs/msg/PoseStamped`` of a :class:`StampedPose`."""
    return _cls(_POSE_STAMPED)(header=header_msg(data.stamp_ns, data.frame_id),
                               pose=_pose(data.position, data.orientation))


def stamped_pose_from_msg(msg: Any) -> StampedPose:
    """:class:`StampedPose` of a ``geometry_msgs/msg/PoseStamped``."""
    return StampedPose(stamp_ns=time_to_ns(msg.header.stamp), frame_id=msg.header.frame_id,
                       position=np.array(_xyz(msg.pose.position)),
                       orientation=np.array(_xyzw(msg.pose.orientation)))


@dataclass(eq=False)
class PoseArrayData(_ArrayEq):
    """Content of ``geometry_msgs/msg/PoseArray``: ``positions`` (N, 3) float64 metres, ``orientations``
    (N, 4) float64 (x, y, z, w) unit quaternions, all in ``frame_id``.

    Raises:
        InputError: wrong shapes, NaN, or non-unit quaternions.
    """

    stamp_ns: int
    frame_id: str
    positions: np.ndarray
    orientations: np.ndarray

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.frame_id = _str(self.frame_id, "frame_id")
        self.positions = _array(self.positions, "positions", np.float64, (None, 3))
        _finite(self.positions, "positions")
        self.orientations = _array(self.orientations, "orientations", np.float64,
                                   (self.positions.shape[0], 4))
        _check_unit(self.orientations, "orientations")


def pose_array_msg(data: PoseArrayData) -> Any:
    """``geometry_msgs/msg/PoseArray`` of a :class:`PoseArrayData`."""
    return _cls(_POSE_ARRAY)(header=header_msg(data.stamp_ns, data.frame_id),
                             poses=[_pose(p, q) for p, q in zip(data.positions, data.orientations)])


def pose_array_from_msg(msg: Any) -> PoseArrayData:
    """:class:`PoseArrayData` of a ``geometry_msgs/msg/PoseArray``."""
    n = len(msg.poses)
    return PoseArrayData(stamp_ns=time_to_ns(msg.header.stamp), frame_id=msg.header.frame_id,
                         positions=np.array([_xyz(p.position) for p in msg.poses]).reshape(n, 3),
                         orientations=np.array([_xyzw(p.orientation) for p in msg.poses]).reshape(n, 4))


@dataclass(eq=False)
class StampedTransform(_ArrayEq):
    """Content of ``geometry_msgs/msg/TransformStamped``: the pose of ``child_frame_id`` in ``frame_id``
    (``translation`` (3,) float64 metres, ``rotation`` (4,) float64 (x, y, z, w) unit quaternion), i.e. the
    transform mapping child coordinates to parent coordinates, as tf2 defines it.

    Raises:
        InputError: empty or equal frame names, wrong shape, NaN, or a non-unit quaternion.
    """

    stamp_ns: int
    frame_id: str
    child_frame_id: str
    translation: np.ndarray
    rotation: np.ndarray

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.frame_id = _str(self.frame_id, "frame_id")
        self.child_frame_id = _str(self.child_frame_id, "child_frame_id")
        if not self.frame_id or not self.child_frame_id or self.frame_id == self.child_frame_id:
            raise InputError(f"transform {self.frame_id!r} -> {self.child_frame_id!r}: frame names must be "
                             "non-empty and different (tf2 rejects it otherwise)")
        self.translation = _array(self.translation, "translation", np.float64, (3,))
        _finite(self.translation, "translation")
        self.rotation = _array(self.rotation, "rotation", np.float64, (4,))
        _check_unit(self.rotation, "rotation")


@dataclass(eq=False)
class TFMessageData(_ArrayEq):
    """Content of ``tf2_msgs/msg/TFMessage``: a tuple of :class:`StampedTransform` (one per body frame)."""

    transforms: tuple[StampedTransform, ...]

    def __post_init__(self) -> None:
        self.transforms = tuple(self.transforms)
        for i, tr in enumerate(self.transforms):
            if not isinstance(tr, StampedTransform):
                raise InputError(f"transforms[{i}]: expected StampedTransform, got {type(tr).__name__}")


def transforms_from_arrays(stamp_ns: int, frame_ids: str | Sequence[str], child_frame_ids: Sequence[str],
                           translations: Any, rotations: Any) -> TFMessageData:
    """Build N transforms sharing one stamp from arrays.

    Args:
        stamp_ns: integer nanoseconds.
        frame_ids: one parent frame for all, or N parent frames.
        child_frame_ids: N child frames.
        translations: ``(N, 3)`` metres; rotations: ``(N, 4)`` (x, y, z, w).

    Raises:
        InputError: lengths differ or a transform is invalid.
    """
    children = _names(child_frame_ids, "child_frame_ids")
    n = len(children)
    parents = (frame_ids,) * n if isinstance(frame_ids, str) else _names(frame_ids, "frame_ids", unique=False)
    if len(parents) != n:
        raise InputError(f"frame_ids: {len(parents)} parents for {n} child frames")
    t = _array(translations, "translations", np.float64, (n, 3))
    r = _array(rotations, "rotations", np.float64, (n, 4))
    return TFMessageData(tuple(StampedTransform(stamp_ns, p, c, t[i], r[i])
                               for i, (p, c) in enumerate(zip(parents, children))))


def tf_message(data: TFMessageData | Iterable[StampedTransform]) -> Any:
    """``tf2_msgs/msg/TFMessage`` of a :class:`TFMessageData` (or an iterable of
    :class:`StampedTransform`)."""
    if not isinstance(data, TFMessageData):
        data = TFMessageData(tuple(data))
    t = get_typestore().types
    out = []
    for tr in data.transforms:
        x, q = tr.translation, tr.rotation
        out.append(t["geometry_msgs/msg/TransformStamped"](
            header=header_msg(tr.stamp_ns, tr.frame_id), child_frame_id=tr.child_frame_id,
            transform=t["geometry_msgs/msg/Transform"](
                translation=t["geometry_msgs/msg/Vector3"](x=float(x[0]), y=float(x[1]), z=float(x[2])),
                rotation=t["geometry_msgs/msg/Quaternion"](x=float(q[0]), y=float(q[1]), z=float(q[2]),
                                                           w=float(q[3])))))
    return t[_TF_MESSAGE](transforms=out)


def tf_message_from_msg(msg: Any) -> TFMessageData:
    """:class:`TFMessageData` of a ``tf2_msgs/msg/TFMessage``."""
    return TFMessageData(tuple(
        StampedTransform(time_to_ns(m.header.stamp), m.header.frame_id, m.child_frame_id,
                         np.array(_xyz(m.transform.translation)), np.array(_xyzw(m.transform.rotation)))
        for m in msg.transforms))


# ----------------------------------------------------------------------------------------------------------
# visualization_msgs/MarkerArray

MARKER_ARROW, MARKER_SPHERE, MARKER_LINE_LIST, MARKER_SPHERE_LIST, MARKER_TEXT = 0, 2, 5, 7, 9
MARKER_ADD, MARKER_DELETE, MARKER_DELETEALL = 0, 2, 3


@dataclass(eq=False)
class MarkerData(_ArrayEq):
    """The subset of ``visualization_msgs/msg/Marker`` empose uses (texture, UV and mesh-file fields stay
    empty).

    Attributes:
        ns, id: marker namespace and id (a marker is replaced by the next one with the same pair).
        type: MARKER_* constant (ROS Marker.type); action: MARKER_ADD / MARKER_DELETE / MARKER_DELETEALL.
        stamp_ns, frame_id: header.
        position: ``(3,)`` float64 metres; orientation: ``(4,)`` float64 (x, y, z, w) unit quaternion.
        scale: ``(3,)`` float64 metres (SPHERE_LIST: diameters; LINE_LIST: scale[0] = line width).
        color: ``(4,)`` float32 RGBA in [0, 1].
        points: ``(N, 3)`` float64 metres in the marker frame; colors: ``(N, 4)`` or ``(0, 4)`` float32.
        lifetime_ns: 0 = forever; frame_locked; text (TEXT_VIEW_FACING); mesh_resource (URI).
    """

    ns: str
    id: int
    type: int
    action: int = MARKER_ADD
    stamp_ns: int = 0
    frame_id: str = ""
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    orientation: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, 1.0]))
    scale: np.ndarray = field(default_factory=lambda: np.ones(3))
    color: np.ndarray = field(default_factory=lambda: np.ones(4, np.float32))
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    colors: np.ndarray = field(default_factory=lambda: np.zeros((0, 4), np.float32))
    lifetime_ns: int = 0
    frame_locked: bool = False
    text: str = ""
    mesh_resource: str = ""

    def __post_init__(self) -> None:
        self.ns = _str(self.ns, "ns")
        self.id = _int(self.id, "id", _INT32_MIN, _INT32_MAX)
        self.type = _int(self.type, "type", 0, 12)
        self.action = _int(self.action, "action", 0, 3)
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.frame_id = _str(self.frame_id, "frame_id")
        self.position = _array(self.position, "position", np.float64, (3,))
        self.orientation = _array(self.orientation, "orientation", np.float64, (4,))
        self.scale = _array(self.scale, "scale", np.float64, (3,))
        self.color = _array(self.color, "color", np.float32, (4,))
        self.points = _array(self.points, "points", np.float64, (None, 3))
        self.colors = _array(self.colors, "colors", np.float32, (None, 4))
        if self.colors.shape[0] not in (0, self.points.shape[0]):
            raise InputError(f"colors: {self.colors.shape[0]} colours for {self.points.shape[0]} points")
        for name in ("position", "scale", "color", "points", "colors"):
            _finite(getattr(self, name), name)
        _check_unit(self.orientation, "orientation")
        self.lifetime_ns = _int(self.lifetime_ns, "lifetime_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        if not isinstance(self.frame_locked, (bool, np.bool_)):
            raise InputError("frame_locked: expected a bool")
        self.frame_locked = bool(self.frame_locked)
        self.text = _str(self.text, "text")
        self.mesh_resource = _str(self.mesh_resource, "mesh_resource")


@dataclass(eq=False)
class MarkerArrayData(_ArrayEq):
    """Content of ``visualization_msgs/msg/MarkerArray``: a tuple of :class:`MarkerData`."""

    markers: tuple[MarkerData, ...]

    def __post_init__(self) -> None:
        self.markers = tuple(self.markers)
        for i, m in enumerate(self.markers):
            if not isinstance(m, MarkerData):
                raise InputError(f"markers[{i}]: expected MarkerData, got {type(m).__name__}")


def sphere_list_marker(stamp_ns: int, frame_id: str, ns: str, id: int, points: Any, diameter: float,
                       color: Sequence[float]) -> MarkerData:
    """A SPHERE_LIST marker: one sphere of ``diameter`` metres per row of ``points`` (N, 3) metres."""
    d = float(diameter)
    return MarkerData(ns=ns, id=id, type=MARKER_SPHERE_LIST, stamp_ns=stamp_ns, frame_id=frame_id,
                      scale=np.array([d, d, d]), color=np.asarray(color, np.float32), points=points)


def line_list_marker(stamp_ns: int, frame_id: str, ns: str, id: int, starts: Any, ends: Any, width: float,
                     color: Sequence[float]) -> MarkerData:
    """A LINE_LIST marker: one segment ``starts[i] -> ends[i]`` ((N, 3) metres each), ``width`` metres wide.

    Raises:
        InputError: starts and ends differ in shape.
    """
    s = _array(starts, "starts", np.float64, (None, 3))
    e = _array(ends, "ends", np.float64, (s.shape[0], 3))
    pts = np.stack([s, e], axis=1).reshape(-1, 3)
    return MarkerData(ns=ns, id=id, type=MARKER_LINE_LIST, stamp_ns=stamp_ns, frame_id=frame_id,
                      scale=np.array([float(width), 0.0, 0.0]), color=np.asarray(color, np.float32),
                      points=pts)


def _marker_msg(m: MarkerData) -> Any:
    t = get_typestore().types
    rgba = t["std_msgs/msg/ColorRGBA"]
    point = t["geometry_msgs/msg/Point"]
    return t["visualization_msgs/msg/Marker"](
        header=header_msg(m.stamp_ns, m.frame_id), ns=m.ns, id=m.id, type=m.type, action=m.action,
        pose=_pose(m.position, m.orientation),
        scale=t["geometry_msgs/msg/Vector3"](x=float(m.scale[0]), y=float(m.scale[1]), z=float(m.scale[2])),
        color=rgba(r=float(m.color[0]), g=float(m.color[1]), b=float(m.color[2]), a=float(m.color[3])),
        lifetime=duration_msg(m.lifetime_ns), frame_locked=m.frame_locked,
        points=[point(x=float(p[0]), y=float(p[1]), z=float(p[2])) for p in m.points],
        colors=[rgba(r=float(c[0]), g=float(c[1]), b=float(c[2]), a=float(c[3])) for c in m.colors],
        texture_resource="",
        texture=t["sensor_msgs/msg/CompressedImage"](header=header_msg(0, ""), format="",
                                                     data=np.zeros(0, np.uint8)),
        uv_coordinates=[], text=m.text, mesh_resource=m.mesh_resource,
        mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
        mesh_use_embedded_materials=False)


def marker_array_msg(data: MarkerArrayData | Iterable[MarkerData]) -> Any:
    """``visualization_msgs/msg/MarkerArray`` of a :class:`MarkerArrayData` (or an iterable of markers)."""
    if not isinstance(data, MarkerArrayData):
        data = MarkerArrayData(tuple(data))
    return _cls(_MARKER_ARRAY)(markers=[_marker_msg(m) for m in data.markers])


def _rgba(c: Any) -> list[float]:
    return [c.r, c.g, c.b, c.a]


def marker_array_from_msg(msg: Any) -> MarkerArrayData:
    """:class:`MarkerArrayData` of a ``visualization_msgs/msg/MarkerArray`` (unsupported fields are
    dropped)."""
    out = []
    for m in msg.markers:
        out.append(MarkerData(
            ns=m.ns, id=int(m.id), type=int(m.type), action=int(m.action),
            stamp_ns=time_to_ns(m.header.stamp),
            frame_id=m.header.frame_id, position=np.array(_xyz(m.pose.position)),
            orientation=np.array(_xyzw(m.pose.orientation)), scale=np.array(_xyz(m.scale)),
            color=np.array(_rgba(m.color), np.float32),
            points=np.array([_xyz(p) for p in m.points], dtype=np.float64).reshape(-1, 3),
            colors=np.array([_rgba(c) for c in m.colors], dtype=np.float32).reshape(-1, 4),
            lifetime_ns=duration_to_ns(m.lifetime), frame_locked=bool(m.frame_locked), text=m.text,
            mesh_resource=m.mesh_resource))
    return MarkerArrayData(tuple(out))


# ----------------------------------------------------------------------------------------------------------
# diagnostic_msgs/DiagnosticArray

DIAG_OK, DIAG_WARN, DIAG_ERROR, DIAG_STALE = 0, 1, 2, 3


@dataclass(eq=False)
class DiagnosticStatusData(_ArrayEq):
    """Content of ``diagnostic_msgs/msg/DiagnosticStatus``.

    Attributes:
        level: DIAG_OK / DIAG_WARN / DIAG_ERROR / DIAG_STALE (0..3).
        name: e.g. "empose_estimator: rate"; message: one line for humans; hardware_id: device id.
        values: ordered (key, value) string pairs (a Mapping is accepted; values are converted with str()).
    """

    level: int
    name: str
    message: str = ""
    hardware_id: str = ""
    values: tuple[tuple[str, str], ...] = ()

    def __post_init__(self) -> None:
        self.level = _int(self.level, "level", DIAG_OK, DIAG_STALE)
        self.name = _str(self.name, "name")
        self.message = _str(self.message, "message")
        self.hardware_id = _str(self.hardware_id, "hardware_id")
        items = self.values.items() if isinstance(self.values, Mapping) else self.values
        pairs = []
        for i, kv in enumerate(items):
            if len(kv) != 2:
                raise InputError(f"values[{i}]: expected a (key, value) pair")
            pairs.append((_str(kv[0], f"values[{i}] key"), str(kv[1])))
        self.values = tuple(pairs)


@dataclass(eq=False)
class DiagnosticArrayData(_ArrayEq):
    """Content of ``diagnostic_msgs/msg/DiagnosticArray``: stamp, statuses, header frame (usually empty)."""

    stamp_ns: int
    statuses: tuple[DiagnosticStatusData, ...]
    frame_id: str = ""

    def __post_init__(self) -> None:
        self.stamp_ns = _int(self.stamp_ns, "stamp_ns", 0, _INT32_MAX * NS_PER_S + NS_PER_S - 1)
        self.statuses = tuple(self.statuses)
        for i, s in enumerate(self.statuses):
            if not isinstance(s, DiagnosticStatusData):
                raise InputError(f"statuses[{i}]: expected DiagnosticStatusData, got {type(s).__name__}")
        self.frame_id = _str(self.frame_id, "frame_id")


def diagnostic_array_msg(data: DiagnosticArrayData) -> Any:
    """``diagnostic_msgs/msg/DiagnosticArray`` of a :class:`DiagnosticArrayData`."""
    t = get_typestore().types
    kv = t["diagnostic_msgs/msg/KeyValue"]
    status = [t["diagnostic_msgs/msg/DiagnosticStatus"](
        level=s.level, name=s.name, message=s.message, hardware_id=s.hardware_id,
        values=[kv(key=k, value=v) for k, v in s.values]) for s in data.statuses]
    return t[_DIAGNOSTIC_ARRAY](header=header_msg(data.stamp_ns, data.frame_id), status=status)


def diagnostic_array_from_msg(msg: Any) -> DiagnosticArrayData:
    """:class:`DiagnosticArrayData` of a ``diagnostic_msgs/msg/DiagnosticArray``."""
    return DiagnosticArrayData(
        stamp_ns=time_to_ns(msg.header.stamp), frame_id=msg.header.frame_id,
        statuses=tuple(DiagnosticStatusData(level=int(s.level), name=s.name, message=s.message,
                                            hardware_id=s.hardware_id,
                                            values=tuple((v.key, v.value) for v in s.values))
                       for s in msg.status))


# ----------------------------------------------------------------------------------------------------------
# std_msgs/String (robot_description)


def string_msg(text: str) -> Any:
    """``std_msgs/msg/String`` (e.g. the URDF on ``robot_description``)."""
    return _cls(_STRING)(data=_str(text, "text"))


def string_from_msg(msg: Any) -> str:
    """The text of a ``std_msgs/msg/String``."""
    return msg.data


# ----------------------------------------------------------------------------------------------------------
# dispatch and CDR

_TO_MSG: dict[type, tuple[str, Any]] = {
    TrackerFrame: (TRACKER_ARRAY, tracker_array_msg),
    BodyEstimateMsgData: (BODY_ESTIMATE, body_estimate_msg),
    JointStateData: (_JOINT_STATE, joint_state_msg),
    TFMessageData: (_TF_MESSAGE, tf_message),
    StampedPose: (_POSE_STAMPED, pose_stamped_msg),
    PoseArrayData: (_POSE_ARRAY, pose_array_msg),
    MarkerArrayData: (_MARKER_ARRAY, marker_array_msg),
    DiagnosticArrayData: (_DIAGNOSTIC_ARRAY, diagnostic_array_msg),
    str: (_STRING, string_msg),
}
_FROM_MSG: dict[str, Any] = {
    TRACKER_ARRAY: tracker_frame_from_msg,
    BODY_ESTIMATE: body_estimate_from_msg,
    _JOINT_STATE: joint_state_from_msg,
    _TF_MESSAGE: tf_message_from_msg,
    _POSE_STAMPED: stamped_pose_from_msg,
    _POSE_ARRAY: pose_array_from_msg,
    _MARKER_ARRAY: marker_array_from_msg,
    _DIAGNOSTIC_ARRAY: diagnostic_array_from_msg,
    _STRING: string_from_msg,
}


def msg_typename(data: Any) -> str:
    """The ROS type (``pkg/msg/Name``) that :func:`to_msg` makes of ``data``.

    Raises:
        InputError: no message type for this Python type.
    """
    entry = _TO_MSG.get(type(data))
    if entry is None:
        raise InputError(f"to_msg: no ROS message for {type(data).__name__}; expected one of "
                         + ", ".join(t.__name__ for t in _TO_MSG))
    return entry[0]


def to_msg(data: Any) -> Any:
    """The rosbags message of a dataclass of this module (or of a ``str`` -> ``std_msgs/String``)."""
    msg_typename(data)
    return _TO_MSG[type(data)][1](data)


def from_msg(msg: Any) -> Any:
    """The dataclass of a rosbags message (dispatch on ``msg.__msgtype__``).

    Raises:
        InputError: the message type has no converter here.
    """
    typename = getattr(msg, "__msgtype__", None)
    if typename not in _FROM_MSG:
        raise InputError(f"from_msg: no converter for message type {typename!r}; expected one of "
                         + ", ".join(_FROM_MSG))
    return _FROM_MSG[typename](msg)


def _numpy_dtype(base: str) -> np.dtype:
    return np.dtype({"bool": np.bool_, "byte": np.uint8, "char": np.uint8, "float32": np.float32,
                     "float64": np.float64}.get(base, base))


def _check_fields(msg: Any, typename: str, path: str, store: Any) -> None:
    """rosbags writes the raw buffer of primitive arrays without a dtype check, so an int64 array in a
    float64[] field silently becomes garbage; refuse that here."""
    if getattr(msg, "__msgtype__", typename) != typename:
        raise InputError(f"{path}: is a {msg.__msgtype__}, expected {typename}")
    for name, desc in store.fielddefs[typename][1]:
        value = getattr(msg, normalize_fieldname(name), None)
        kind, rest = desc
        where = f"{path}.{name}"
        if kind == Nodetype.NAME:
            _check_fields(value, rest, where, store)
        elif kind in (Nodetype.ARRAY, Nodetype.SEQUENCE):
            (sub_kind, sub), n = rest
            if sub_kind == Nodetype.NAME:
                for i, v in enumerate(value):
                    _check_fields(v, sub, f"{where}[{i}]", store)
            elif sub[0] not in ("string", "wstring"):
                want = _numpy_dtype(sub[0])
                if not isinstance(value, np.ndarray) or value.dtype != want or value.ndim != 1:
                    got = f"{value.dtype} array of shape {value.shape}" if isinstance(value, np.ndarray) \
                        else type(value).__name__
                    raise InputError(f"{where}: expected a 1-D numpy {want} array, got {got}")
            if kind == Nodetype.ARRAY and len(value) != n:
                raise InputError(f"{where}: {len(value)} elements, expected exactly {n}")


def serialize(msg: Any, typename: str | None = None, *, check: bool = True) -> bytes:
    """CDR bytes (little-endian, header ``00 01 00 00``) of a rosbags message, as ROS 2 sends and records
    them.

    Args:
        msg: a rosbags message object (e.g. from :func:`to_msg`).
        typename: ``pkg/msg/Name``; None = ``msg.__msgtype__``.
        check: verify primitive-array dtypes first (rosbags would silently write wrong bytes).

    Raises:
        InputError: unknown type, or a field of the wrong type / dtype.
    """
    store = get_typestore()
    typename = typename or getattr(msg, "__msgtype__", None)
    if typename not in store.fielddefs:
        raise InputError(f"serialize: unknown message type {typename!r}")
    if check:
        _check_fields(msg, typename, typename.rsplit("/", 1)[1], store)
    try:
        return bytes(store.serialize_cdr(msg, typename))
    except Exception as exc:  # rosbags raises AttributeError/struct.error/... for bad field values
        raise InputError(f"serialize {typename}: bad field value ({type(exc).__name__}: {exc})") from None


def deserialize(data: bytes | bytearray | memoryview, typename: str) -> Any:
    """The rosbags message of ``typename`` in CDR ``data`` (either endianness; up to 3 bytes of DDS
    alignment padding after the message are accepted).

    Raises:
        InputError: unknown type, or the bytes are not a CDR ``typename`` (header, truncation, size).
    """
    store = get_typestore()
    if typename not in store.fielddefs:
        raise InputError(f"deserialize: unknown message type {typename!r}")
    raw = bytes(data)
    if len(raw) < 4 or raw[0] != 0 or raw[1] not in (0, 1):
        raise InputError(f"deserialize {typename}: {len(raw)} bytes do not start with a CDR encapsulation "
                         f"header (00 00 / 00 01), got {raw[:4].hex(' ') or 'nothing'}")
    try:
        return store.deserialize_cdr(raw, typename)
    except Exception as exc:
        raise InputError(f"deserialize {typename}: {len(raw)} bytes are not a valid message "
                         f"({type(exc).__name__}: {exc})") from None

