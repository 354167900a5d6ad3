"""The runtime interface the node logic speaks to, so one node class runs on rclpy, on plain Cyclone DDS
or in memory (tests).

A node (:class:`~empose_ros.sensor_node.SensorNode`, :class:`~empose_ros.estimator_node.EstimatorNode`)
gets a :class:`Runtime` and only uses:

* ``runtime.parameters(cls)`` - the node's parameter dataclass (:mod:`empose_ros.params`), declared with
  descriptors on rclpy, parsed from ``--param`` / YAML on DDS, from a dict in memory;
* ``runtime.create_publisher(topic, typename, qos)`` -> :class:`Publisher` whose ``publish(msg)`` takes a
  rosbags message object of ``typename`` (``pkg/msg/Name``, built by :mod:`empose_ros.msgs.convert`);
* ``runtime.create_subscription(topic, typename, callback, qos)`` - ``callback(msg)`` gets a rosbags
  message; callbacks and timers of one runtime never run concurrently (like rclpy's single-threaded
  executor);
* ``runtime.create_timer(period_s, callback)``;
* ``runtime.clock.now_ns()`` (ROS time: sim time under ``use_sim_time``) and ``runtime.clock.use_sim_time``;
* ``runtime.logger`` - a :class:`NodeLogger` with once-per-cause throttling and counters.

Messages cross the runtime as rosbags objects; the adapters move them as CDR bytes (rosbags' CDR is
byte-identical to ROS 2's), so no rclpy message classes are needed in the node logic.

:class:`InMemoryRuntime` is a complete in-process implementation with a manual clock, used by the tests
and usable for offline processing.
"""
from __future__ import annotations

import abc
import heapq
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, TypeVar

from empose_core.errors import InputError
from empose_ros.qos import QosSpec, compatible

T = TypeVar("T")
NS_PER_S = 1_000_000_000

LEVELS = ("debug", "info", "warning", "error")


class Clock(abc.ABC):
    """The node's clock: ROS time (``/clock`` under ``use_sim_time``, else the system clock)."""

    use_sim_time: bool = False

    @abc.abstractmethod
    def now_ns(self) -> int:
        """Current time, integer nanoseconds since the epoch (sim time: of the last ``/clock``; 0 before one)."""


class SystemClock(Clock):
    """Wall-clock ROS time (``time.time_ns()``), as rclpy's ROS clock without sim time."""

    def now_ns(self) -> int:
        return time.time_ns()


class ManualClock(Clock):
    """A clock that only moves when told (tests, offline replay)."""

    def __init__(self, start_ns: int = 1_700_000_000 * NS_PER_S, use_sim_time: bool = False) -> None:
        self._ns = int(start_ns)
        self.use_sim_time = use_sim_time

    def now_ns(self) -> int:
        return self._ns

    def set_ns(self, ns: int) -> None:
        self._ns = int(ns)

    def advance(self, seconds: float) -> None:
        self._ns += int(round(seconds * NS_PER_S))


class NodeLogger:
    """Logging with once-per-cause throttling and counters.

    ``warn_once(cause, message)`` logs the first occurrence of ``cause`` (with a note that further ones are
    counted), then only counts; if more occurred, one summary line ``"<message> (N times in total)"`` is
    logged at most every ``repeat_s`` seconds. ``counts`` holds every cause's total (for diagnostics).

    Args:
        emit: ``emit(level, text)`` with level in ``debug/info/warning/error`` (the adapter's backend).
        repeat_s: minimum seconds between two summary lines of one cause.
        monotonic: time source for the throttling (seconds).
    """

    def __init__(self, emit: Callable[[str, str], None], repeat_s: float = 10.0,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        self._emit = emit
        self.repeat_s = float(repeat_s)
        self._monotonic = monotonic
        self.counts: dict[str, int] = {}
        self._last: dict[str, tuple[float, int]] = {}

    def debug(self, text: str) -> None:
        self._emit("debug", text)

    def info(self, text: str) -> None:
        self._emit("info", text)

    def warning(self, text: str) -> None:
        self._emit("warning", text)

    def error(self, text: str) -> None:
        self._emit("error", text)

    def once(self, cause: str, text: str, level: str = "warning") -> int:
        """Count ``cause``; log ``text`` the first time and a throttled summary later. Returns the count."""
        n = self.counts.get(cause, 0) + 1
        self.counts[cause] = n
        now = self._monotonic()
        if n == 1:
            self._last[cause] = (now, 1)
            self._emit(level, f"{text} [{cause}; further occurrences are counted]")
        else:
            t_last, n_last = self._last[cause]
            if now - t_last >= self.repeat_s:
                self._last[cause] = (now, n)
                self._emit(level, f"{text} [{cause}: {n} times in total, {n - n_last} since the last report]")
        return n

    warn_once = once

    def count(self, cause: str) -> int:
        """How often ``cause`` was reported (0 if never)."""
        return self.counts.get(cause, 0)


class Publisher(abc.ABC):
    """A publisher of one topic; ``publish`` takes a rosbags message of ``typename``."""

    topic: str
    typename: str
    qos: QosSpec

    @abc.abstractmethod
    def publish(self, msg: Any) -> None:
        """Send ``msg`` (rosbags message object)."""

    def subscription_count(self) -> int:
        """Matched subscriptions, or -1 if the runtime cannot tell."""
        return -1


class Subscription(abc.ABC):
    """A subscription; its callback gets rosbags message objects."""

    topic: str
    typename: str
    qos: QosSpec


class Timer(abc.ABC):
    """A periodic timer."""

    period_s: float

    @abc.abstractmethod
    def cancel(self) -> None:
        """Stop the timer."""


class Runtime(abc.ABC):
    """What a node needs from its middleware (module docstring).

    Attributes:
        node_name: the node's name (e.g. ``empose_estimator``).
        namespace: its namespace (``""`` = root).
        logger: :class:`NodeLogger`.
        clock: :class:`Clock`.
    """

    node_name: str
    namespace: str
    logger: NodeLogger
    clock: Clock

    @abc.abstractmethod
    def parameters(self, cls: type[T]) -> T:
        """Declare the fields of the parameter dataclass ``cls`` and return their values.

        Raises:
            InputError: a value of the wrong type / range, or an unknown parameter was given.
        """

    @abc.abstractmethod
    def create_publisher(self, topic: str, typename: str, qos: QosSpec) -> Publisher:
        """A publisher on ``topic`` (relative names are resolved in the node's namespace)."""

    @abc.abstractmethod
    def create_subscription(self, topic: str, typename: str, callback: Callable[[Any], None],
                            qos: QosSpec) -> Subscription:
        """Subscribe; ``callback(msg)`` runs on the runtime's executor."""

    @abc.abstractmethod
    def create_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        """Call ``callback()`` every ``period_s`` seconds (> 0)."""


# ----------------------------------------------------------------------------------------------------------
# per-frame message construction


class Messages:
    """Fast construction and CDR of the per-frame messages (the 120 Hz hot path).

    :mod:`empose_ros.msgs.convert` validates every field and looks the typestore up on each call, which
    costs about a millisecond per nested message (the lookup re-resolves the ``.msg`` directory); at
    120 Hz with ~9 outputs per frame that is more than the frame period. This class fetches the rosbags
    typestore once and builds the same rosbags objects from arrays the caller has already checked
    (finite values, unit quaternions (x, y, z, w), metres, integer-nanosecond stamps). The bytes are
    those of :func:`empose_ros.msgs.convert.serialize` (rosbags' CDR, little-endian, header ``00 01 00 00``).
    """

    def __init__(self) -> None:
        from empose_ros.msgs.typestore import get_typestore

        self.store = get_typestore()
        t = self.store.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Duration = t["builtin_interfaces/msg/Duration"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self.Transform = t["geometry_msgs/msg/Transform"]
        self.TransformStamped = t["geometry_msgs/msg/TransformStamped"]
        self.types = t

    def time(self, ns: int) -> Any:
        """``builtin_interfaces/Time`` of integer nanoseconds (>= 0)."""
        ns = int(ns)
        return self.Time(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)

    def duration(self, ns: int) -> Any:
        """``builtin_interfaces/Duration`` of integer nanoseconds."""
        ns = int(ns)
        return self.Duration(sec=ns // NS_PER_S, nanosec=ns % NS_PER_S)

    def header(self, ns: int, frame_id: str) -> Any:
        return self.Header(stamp=self.time(ns), frame_id=frame_id)

    def point(self, p: Any) -> Any:
        return self.Point(x=float(p[0]), y=float(p[1]), z=float(p[2]))

    def quaternion(self, q: Any) -> Any:
        """(x, y, z, w) -> ``geometry_msgs/Quaternion``."""
        return self.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def pose(self, p: Any, q: Any) -> Any:
        return self.Pose(position=self.point(p), orientation=self.quaternion(q))

    def pose_stamped(self, ns: int, frame_id: str, p: Any, q: Any) -> Any:
        return self.PoseStamped(header=self.header(ns, frame_id), pose=self.pose(p, q))

    def transforms(self, ns: int, parents: Any, children: Any, translations: Any, rotations: Any) -> Any:
        """``tf2_msgs/TFMessage`` of N transforms sharing a stamp (translations (N, 3) m, rotations (N, 4)
        (x, y, z, w), each the pose of the child in the parent)."""
        h = [self.header(ns, f) for f in parents]
        v, q = self.Vector3, self.Quaternion
        items = [self.TransformStamped(header=h[i], child_frame_id=c, transform=self.Transform(
            translation=v(x=float(t[0]), y=float(t[1]), z=float(t[2])),
            rotation=q(x=float(r[0]), y=float(r[1]), z=float(r[2]), w=float(r[3]))))
            for i, (c, t, r) in enumerate(zip(children, translations, rotations))]
        return self.types["tf2_msgs/msg/TFMessage"](transforms=items)

    def serialize(self, msg: Any, typename: str) -> bytes:
        """CDR bytes of a rosbags message (no field checks: the builders here produce the right dtypes)."""
        return bytes(self.store.serialize_cdr(msg, typename))

    def deserialize(self, data: bytes | memoryview, typename: str) -> Any:
        """The rosbags message in CDR ``data``.

        Raises:
            InputError: the bytes are not a ``typename`` message.
        """
        try:
            return self.store.deserialize_cdr(bytes(data), typename)
        except Exception as exc:
            raise InputError(f"{len(data)} bytes are not a valid {typename} ({type(exc).__name__}: {exc})") \
                from None


_MESSAGES: Messages | None = None


def messages() -> Messages:
    """The process-wide :class:`Messages` (created on first use)."""
    global _MESSAGES
    if _MESSAGES is None:
        _MESSAGES = Messages()
    return _MESSAGES


# ----------------------------------------------------------------------------------------------------------
# in memory


def resolve_topic(topic: str, namespace: str, node_name: str) -> str:
    """ROS name resolution for topics: ``/a`` stays, ``a`` -> ``/<ns>/a``, ``~/a`` -> ``/<ns>/<node>/a``.

    Raises:
        InputError: an empty name.
    """
    if not topic:
        raise InputError("empty topic name")
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    if topic.startswith("/"):
        return topic
    if topic.startswith("~"):
        return f"{ns}/{node_name}{topic[1:]}" if topic[1:].startswith("/") else f"{ns}/{node_name}/{topic[1:]}"
    return f"{ns}/{topic}"


@dataclass
class _MemPublisher(Publisher):
    runtime: "InMemoryRuntime"
    topic: str
    typename: str
    qos: QosSpec
    messages: list = field(default_factory=list)

    def publish(self, msg: Any) -> None:
        self.runtime._publish(self, msg)

    def subscription_count(self) -> int:
        return self.runtime.subscriber_count(self.topic)


@dataclass
class _MemSubscription(Subscription):
    topic: str
    typename: str
    qos: QosSpec
    callback: Callable[[Any], None]


class _MemTimer(Timer):
    def __init__(self, runtime: "InMemoryRuntime", period_s: float, callback: Callable[[], None], seq: int):
        self.period_s = period_s
        self.callback = callback
        self.cancelled = False
        self.seq = seq
        self.runtime = runtime

    def cancel(self) -> None:
        self.cancelled = True


class InMemoryRuntime(Runtime):
    """A runtime without middleware: published messages are recorded (and delivered to in-memory
    subscriptions of the same topic), timers fire when the manual clock is advanced.

    Args:
        node_name: the node's name.
        params: parameter values (name -> value) as a YAML file or ``--param`` would give them.
        clock: a :class:`ManualClock` driving the timers (default: one at 2023-11-14); also the node's clock
            unless ``sim_clock`` is given.
        sim_clock: a separate ROS clock for the node, as ``/clock`` under ``use_sim_time`` would set it
            (timers keep running on ``clock``, as on the DDS runtime).
        roundtrip: every published / delivered message goes through CDR serialization and back (checks
            that the node builds wire-valid messages).
        external_subscribers: report this many extra matched subscriptions on every topic (as if tools
            like rviz listened), so that nodes do not skip optional outputs.

    Attributes:
        published: topic -> list of the rosbags messages published on it, in order.
        log: list of (level, text) logged by the node.
    """

    def __init__(self, node_name: str = "node", params: Mapping[str, Any] | None = None,
                 clock: ManualClock | None = None, namespace: str = "", roundtrip: bool = True,
                 external_subscribers: int = 1, sim_clock: ManualClock | None = None) -> None:
        self.node_name = node_name
        self.namespace = namespace
        self.wall = clock if clock is not None else ManualClock()
        self.clock = sim_clock if sim_clock is not None else self.wall
        self.log: list[tuple[str, str]] = []
        self.logger = NodeLogger(lambda lvl, txt: self.log.append((lvl, txt)),
                                 monotonic=lambda: self.wall.now_ns() / NS_PER_S)
        self.param_values = dict(params or {})
        self.roundtrip = roundtrip
        self.external_subscribers = external_subscribers
        self.publishers: dict[str, _MemPublisher] = {}
        self.subscriptions: list[_MemSubscription] = []
        self.published: dict[str, list] = {}
        self._timers: list[tuple[int, int, _MemTimer]] = []
        self._seq = 0

    # -- Runtime ----------------------------------------------------------------------------------------
    def parameters(self, cls: type[T]) -> T:
        from empose_ros.params import resolve, split_runtime_params

        values, sim = split_runtime_params(self.param_values, "InMemoryRuntime params")
        self.clock.use_sim_time = sim
        return resolve(cls, values, f"parameters of {self.node_name}")

    def create_publisher(self, topic: str, typename: str, qos: QosSpec) -> Publisher:
        name = resolve_topic(topic, self.namespace, self.node_name)
        if name in self.publishers:
            raise InputError(f"{self.node_name}: a second publisher on {name}")
        pub = _MemPublisher(self, name, typename, qos)
        self.publishers[name] = pub
        self.published.setdefault(name, [])
        return pub

    def create_subscription(self, topic: str, typename: str, callback: Callable[[Any], None],
                            qos: QosSpec) -> Subscription:
        sub = _MemSubscription(resolve_topic(topic, self.namespace, self.node_name), typename, qos, callback)
        self.subscriptions.append(sub)
        return sub

    def create_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        if not period_s > 0:
            raise InputError(f"timer period must be > 0 s, got {period_s!r}")
        self._seq += 1
        t = _MemTimer(self, float(period_s), callback, self._seq)
        heapq.heappush(self._timers, (self.wall.now_ns() + int(round(period_s * NS_PER_S)), t.seq, t))
        return t

    # -- driving it -------------------------------------------------------------------------------------
    def subscriber_count(self, topic: str) -> int:
        return self.external_subscribers + sum(1 for s in self.subscriptions if s.topic == topic)

    def _roundtrip(self, msg: Any, typename: str) -> Any:
        if not self.roundtrip:
            return msg
        from empose_ros.msgs.convert import deserialize, serialize

        return deserialize(serialize(msg, typename), typename)

    def _publish(self, pub: _MemPublisher, msg: Any) -> None:
        if getattr(msg, "__msgtype__", None) != pub.typename:
            raise InputError(f"publish on {pub.topic}: got {getattr(msg, '__msgtype__', type(msg).__name__)}, "
                             f"expected {pub.typename}")
        msg = self._roundtrip(msg, pub.typename)
        self.published[pub.topic].append(msg)
        for sub in list(self.subscriptions):
            if sub.topic == pub.topic and sub.typename == pub.typename and compatible(pub.qos, sub.qos):
                sub.callback(msg)

    def deliver(self, topic: str, msg: Any) -> int:
        """Hand ``msg`` to every subscription of ``topic`` (as a remote publisher would). Returns how many."""
        name = resolve_topic(topic, self.namespace, self.node_name)
        n = 0
        for sub in list(self.subscriptions):
            if sub.topic == name:
                sub.callback(self._roundtrip(msg, sub.typename))
                n += 1
        return n

    def advance(self, seconds: float) -> int:
        """Move the (timer) clock forward by ``seconds``, firing due timers in time order. Returns the
        callbacks run."""
        end = self.wall.now_ns() + int(round(seconds * NS_PER_S))
        fired = 0
        while self._timers and self._timers[0][0] <= end:
            due, seq, t = heapq.heappop(self._timers)
            if t.cancelled:
                continue
            self.wall.set_ns(max(due, self.wall.now_ns()))
            t.callback()
            fired += 1
            heapq.heappush(self._timers, (due + int(round(t.period_s * NS_PER_S)), seq, t))
        self.wall.set_ns(end)
        return fired

    def messages(self, topic: str) -> list:
        """The messages published on ``topic`` so far (resolved name; empty list if none)."""
        return self.published.get(resolve_topic(topic, self.namespace, self.node_name), [])
