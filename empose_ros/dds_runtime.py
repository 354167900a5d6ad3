"""A ROS 2-compatible runtime on plain Cyclone DDS (the ``cyclonedds`` PyPI binding), without rclpy.

The nodes run unchanged on it (``empose node sensor|estimator``) and talk to real ROS 2 Jazzy nodes,
following ros-conventions.md Part B:

* **names**: topic ``/a/b`` -> DDS topic ``rt/a/b``; type ``pkg/msg/Name`` -> ``pkg::msg::dds_::Name_``
  (classes from :mod:`empose_ros.msgs.dds_types`, final extensibility, XCDR1);
* **QoS** (§B3.1, rmw_cyclonedds ``create_readwrite_qos``): history / depth, reliability (reliable with an
  infinite max blocking time), durability as the :class:`~empose_ros.qos.QosSpec` says;
  ``WriterDataLifecycle(autodispose=False)``; transient-local endpoints get a DurabilityService whose
  history equals the history QoS;
* **graph presence** (§B4.2-B4.3): participant USER_DATA ``enclave=/;``; every endpoint's USER_DATA
  ``typehash=RIHS01_<hash>;`` (REP-2011, :func:`empose_ros.msgs.typestore.type_hash`); a
  ``rmw_dds_common/msg/ParticipantEntitiesInfo`` on the DDS topic ``ros_discovery_info`` (no ``rt/``;
  reliable, transient local, keep-last 1) listing this node with the GIDs (16-byte GUIDs) of its
  readers and writers, republished when they change, so ``ros2 node list`` shows the node and
  ``ros2 topic info -v`` names it;
* **domain**: ``domain_id`` argument, else ``ROS_DOMAIN_ID`` (default 0; keep to 0-101). Configuration:
  ``CYCLONEDDS_URI`` if set; else with ``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` (or the deprecated
  ``ROS_LOCALHOST_ONLY=1``) the loopback-only configuration of :func:`loopback_config` (what
  rmw_cyclonedds generates for that setting); else Cyclone's default (multicast on the best interface);
* **executor**: one thread runs every subscription callback (a WaitSet on the readers, samples taken
  as raw CDR and decoded with rosbags) and every timer, so node code never runs concurrently; timers
  keep their average rate (a tick more than one period late is skipped, not bunched);
* **time**: ``use_sim_time`` subscribes to ``/clock`` (``rosgraph_msgs/Clock``, best effort, depth 1) and
  ``clock.now_ns()`` returns the last value (0 before the first); timers stay on the wall clock;
* **shutdown**: :meth:`DdsRuntime.spin` returns on SIGINT / SIGTERM (handlers installed by
  :meth:`install_signal_handlers`); :meth:`close` stops the executor, withdraws the node from
  ``ros_discovery_info`` and deletes the participant, so peers see the endpoints leave at once.

Messages are written and taken as raw CDR through the binding's ``_clayer.ddspy_write`` /
``ddspy_take`` (private API of cyclonedds 11.0.1, about 4x less CPU than its Python serializer,
ros-conventions §B1.2), with rosbags producing / reading the bytes; if those functions are missing, the
typed API with the generated dataclasses is used instead (same bytes, slower).
"""
from __future__ import annotations

import os
import signal
import sys
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Mapping, TypeVar

from empose_core.errors import InputError
from empose_ros import qos as Q
from empose_ros.runtime import (NS_PER_S, Clock, NodeLogger, Publisher, Runtime, Subscription, SystemClock, Timer,
                                messages, resolve_topic)

T = TypeVar("T")

ROS_DISCOVERY_TOPIC = "ros_discovery_info"
PARTICIPANT_ENTITIES_INFO = "rmw_dds_common/msg/ParticipantEntitiesInfo"
CLOCK_TYPE = "rosgraph_msgs/msg/Clock"
MAX_DOMAIN_ID = 232
_TAKE_N = 256


def loopback_config(lease_duration_s: float | None = None, max_participant_index: int = 32) -> str:
    """Cyclone DDS XML restricting discovery and data to the loopback interface (unicast, no multicast).

    Args:
        lease_duration_s: participant lease (a killed process is noticed after about this long); None =
            Cyclone's default (10 s). 1 s is good for tests (ros-conventions §B5.3).
        max_participant_index: processes per domain that can take part (``ParticipantIndex auto``).
    """
    lease = (f"<LeaseDuration>{lease_duration_s:g}s</LeaseDuration>" if lease_duration_s else "")
    return ("<CycloneDDS><Domain Id=\"any\"><General><Interfaces><NetworkInterface name=\"lo\"/></Interfaces>"
            "<AllowMulticast>false</AllowMulticast></General><Discovery><ParticipantIndex>auto</ParticipantIndex>"
            f"<MaxAutoParticipantIndex>{max_participant_index}</MaxAutoParticipantIndex>"
            f"<Peers><Peer address=\"127.0.0.1\"/></Peers>{lease}</Discovery></Domain></CycloneDDS>")


def dds_topic_name(resolved: str) -> str:
    """ROS topic -> DDS topic: ``/a/b`` -> ``rt/a/b`` (the name must be fully resolved, starting with '/')."""
    if not resolved.startswith("/"):
        raise InputError(f"topic {resolved!r}: expected a resolved name starting with '/'")
    return "rt" + resolved


def domain_id_from_env(domain_id: int | None = None) -> int:
    """``domain_id`` if given, else ``ROS_DOMAIN_ID`` (default 0).

    Raises:
        InputError: not an integer in [0, 232] (Cyclone's port formula overflows above; keep to 0-101).
    """
    raw: Any = domain_id if domain_id is not None else os.environ.get("ROS_DOMAIN_ID", "0") or "0"
    try:
        d = int(raw)
    except (TypeError, ValueError):
        raise InputError(f"ROS domain id {raw!r}: expected an integer in [0, 101]") from None
    if not 0 <= d <= MAX_DOMAIN_ID:
        raise InputError(f"ROS domain id {d}: out of range [0, {MAX_DOMAIN_ID}] (use 0-101)")
    return d


def to_cyclone_qos(spec: Q.QosSpec, writer: bool, user_data: bytes | None = None) -> Any:
    """The ``cyclonedds.core.Qos`` of a :class:`~empose_ros.qos.QosSpec` as rmw_cyclonedds builds it (§B3.1)."""
    from cyclonedds.core import Policy, Qos
    from cyclonedds.util import duration

    hist = Policy.History.KeepAll if spec.history == Q.KEEP_ALL else Policy.History.KeepLast(spec.depth)
    pol = [hist,
           Policy.Reliability.Reliable(duration(infinite=True)) if spec.reliability == Q.RELIABLE
           else Policy.Reliability.BestEffort,
           Policy.Durability.TransientLocal if spec.durability == Q.TRANSIENT_LOCAL else Policy.Durability.Volatile]
    if spec.durability == Q.TRANSIENT_LOCAL:
        pol.append(Policy.DurabilityService(cleanup_delay=0, history=hist, max_samples=-1, max_instances=-1,
                                            max_samples_per_instance=-1))
    if writer:
        pol.append(Policy.WriterDataLifecycle(autodispose=False))
    if user_data is not None:
        pol.append(Policy.Userdata(user_data))
    return Qos(*pol)


def _raw_api() -> tuple[Any, Any] | None:
    try:
        from cyclonedds._clayer import ddspy_take, ddspy_write
    except ImportError:
        return None
    return ddspy_write, ddspy_take


class _SimClock(Clock):
    def __init__(self) -> None:
        self.use_sim_time = True
        self._ns = 0

    def now_ns(self) -> int:
        return self._ns


@dataclass
class _DdsPublisher(Publisher):
    runtime: "DdsRuntime"
    topic: str
    typename: str
    qos: Q.QosSpec
    writer: Any = None
    count: int = 0

    def publish(self, msg: Any) -> None:
        self.runtime._write(self, msg)
        self.count += 1

    def subscription_count(self) -> int:
        try:
            return len(self.writer.get_matched_subscriptions())
        except Exception:
            return -1


@dataclass
class _DdsSubscription(Subscription):
    topic: str
    typename: str
    qos: Q.QosSpec
    callback: Callable[[Any], None]
    reader: Any = None
    received: int = 0


@dataclass(order=True)
class _DdsTimer(Timer):
    due: float
    seq: int
    period_s: float = field(compare=False)
    callback: Callable[[], None] = field(compare=False)
    cancelled: bool = field(default=False, compare=False)
    skipped: int = field(default=0, compare=False)

    def cancel(self) -> None:
        self.cancelled = True


class DdsRuntime(Runtime):
    """The Cyclone DDS runtime (module docstring).

    Args:
        node_name: ROS node name.
        params: parameter values (``--param`` / ``--params-file``), ``use_sim_time`` included.
        namespace: ROS namespace (``""`` = root).
        domain_id: DDS domain (None = ``ROS_DOMAIN_ID`` or 0).
        config: Cyclone XML for this domain (None = ``CYCLONEDDS_URI`` / the discovery-range rule).
        raw: write/take raw CDR through the private fast path when available.
        stream: where log lines go (default stderr).

    Raises:
        InputError: bad domain id, or Cyclone cannot start (e.g. no usable network interface, bad XML).
    """

    def __init__(self, node_name: str, params: Mapping[str, Any] | None = None, namespace: str = "",
                 domain_id: int | None = None, config: str | None = None, raw: bool = True,
                 stream: Any = None) -> None:
        from cyclonedds.core import GuardCondition, Policy, Qos, WaitSet
        from cyclonedds.domain import Domain, DomainParticipant

        from empose_ros.params import split_runtime_params

        self.node_name = node_name
        self.namespace = "/" + namespace.strip("/") if namespace.strip("/") else ""
        self._stream = stream if stream is not None else sys.stderr
        self.logger = NodeLogger(self._emit)
        self._values, sim = split_runtime_params(dict(params or {}), f"parameters of {node_name}")
        self.clock: Clock = _SimClock() if sim else SystemClock()
        self.domain_id = domain_id_from_env(domain_id)
        if config is None and not os.environ.get("CYCLONEDDS_URI") and (
                os.environ.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").upper() == "LOCALHOST"
                or os.environ.get("ROS_LOCALHOST_ONLY", "") == "1"):
            config = loopback_config()
        from cyclonedds.core import DDSException

        try:
            self._domain = Domain(self.domain_id, config) if config is not None else None  # kept alive on purpose
            self.participant = DomainParticipant(self.domain_id, qos=Qos(Policy.Userdata(b"enclave=/;")))
        except DDSException as exc:
            where = "CYCLONEDDS_URI" if os.environ.get("CYCLONEDDS_URI") else "the network interfaces"
            raise InputError(f"Cyclone DDS cannot start on domain {self.domain_id} ({exc}); check {where}") from None
        self._raw = _raw_api() if raw else None
        self._msgs = messages()
        self._topics: dict[tuple[str, str], Any] = {}
        self._hashes: dict[str, str] = {}
        self.publishers: list[_DdsPublisher] = []
        self.subscriptions: list[_DdsSubscription] = []
        self._timers: list[_DdsTimer] = []
        self._seq = 0
        self._lock = threading.RLock()
        self._waitset = WaitSet(self.participant)
        self._guard = GuardCondition(self.participant)
        self._waitset.attach(self._guard)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._closed = False
        self._graph_dirty = True
        self._discovery_writer = self._make_discovery_writer()
        if sim:
            self.create_subscription("/clock", CLOCK_TYPE, self._on_clock, Q.QosSpec(depth=1,
                                                                                     reliability=Q.BEST_EFFORT))

    # -- logging ----------------------------------------------------------------------------------------
    def _emit(self, level: str, text: str) -> None:
        t = time.time()
        name = f"{self.namespace.strip('/')}.{self.node_name}" if self.namespace else self.node_name
        print(f"[{level.upper()}] [{t:.9f}] [{name}]: {text}", file=self._stream, flush=True)

    # -- Runtime ----------------------------------------------------------------------------------------
    def parameters(self, cls: type[T]) -> T:
        from empose_ros.params import resolve

        return resolve(cls, self._values, f"parameters of {self.node_name}")

    def _type_hash(self, typename: str) -> str:
        if typename not in self._hashes:
            from empose_ros.msgs.typestore import type_hash

            self._hashes[typename] = type_hash(typename)
        return self._hashes[typename]

    def _topic(self, dds_name: str, typename: str) -> Any:
        from cyclonedds.topic import Topic

        from empose_ros.msgs.dds_types import dds_type

        key = (dds_name, typename)
        if key not in self._topics:
            self._topics[key] = Topic(self.participant, dds_name, dds_type(typename))
        return self._topics[key]

    def _make_discovery_writer(self) -> Any:
        from cyclonedds.pub import DataWriter

        spec = Q.QosSpec(depth=1, durability=Q.TRANSIENT_LOCAL)
        ud = f"typehash={self._type_hash(PARTICIPANT_ENTITIES_INFO)};".encode()
        return DataWriter(self.participant, self._topic(ROS_DISCOVERY_TOPIC, PARTICIPANT_ENTITIES_INFO),
                          qos=to_cyclone_qos(spec, writer=True, user_data=ud))

    def create_publisher(self, topic: str, typename: str, qos: Q.QosSpec) -> Publisher:
        from cyclonedds.pub import DataWriter

        name = resolve_topic(topic, self.namespace, self.node_name)
        ud = f"typehash={self._type_hash(typename)};".encode()
        with self._lock:
            w = DataWriter(self.participant, self._topic(dds_topic_name(name), typename),
                           qos=to_cyclone_qos(qos, writer=True, user_data=ud))
            pub = _DdsPublisher(self, name, typename, qos, w)
            self.publishers.append(pub)
            self._graph_changed()
        return pub

    def create_subscription(self, topic: str, typename: str, callback: Callable[[Any], None],
                            qos: Q.QosSpec) -> Subscription:
        from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState
        from cyclonedds.sub import DataReader

        name = resolve_topic(topic, self.namespace, self.node_name)
        ud = f"typehash={self._type_hash(typename)};".encode()
        with self._lock:
            r = DataReader(self.participant, self._topic(dds_topic_name(name), typename),
                           qos=to_cyclone_qos(qos, writer=False, user_data=ud))
            sub = _DdsSubscription(name, typename, qos, callback, r)
            self._waitset.attach(ReadCondition(r, SampleState.Any | ViewState.Any | InstanceState.Any))
            self.subscriptions.append(sub)
            self._graph_changed()
        return sub

    def create_raw_subscription(self, topic: str, typename: str, callback: Callable[[bytes], None],
                                qos: Q.QosSpec) -> Subscription:
        """Like :meth:`create_subscription`, but ``callback`` gets the CDR bytes (header ``00 01 00 00``,
        possibly padded to 4) undecoded: for recorders and monitors that need not decode every sample."""
        sub = self.create_subscription(topic, typename, callback, qos)
        sub.raw = True  # type: ignore[attr-defined]
        return sub

    def create_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        if not (isinstance(period_s, (int, float)) and period_s > 0):
            raise InputError(f"timer period must be > 0 s, got {period_s!r}")
        with self._lock:
            self._seq += 1
            t = _DdsTimer(time.monotonic() + period_s, self._seq, float(period_s), callback)
            self._timers.append(t)
        self._guard.set(True)
        return t

    # -- graph ------------------------------------------------------------------------------------------
    def _graph_changed(self) -> None:
        self._graph_dirty = True
        self._publish_graph()

    def _publish_graph(self, include_node: bool = True) -> None:
        import numpy as np

        t = self._msgs.types
        gid = t["rmw_dds_common/msg/Gid"]

        def g(entity: Any) -> Any:
            return gid(data=np.frombuffer(entity.guid.bytes, dtype=np.uint8).copy())

        nodes = []
        if include_node:
            nodes.append(t["rmw_dds_common/msg/NodeEntitiesInfo"](
                node_namespace=self.namespace or "/", node_name=self.node_name,
                reader_gid_seq=[g(s.reader) for s in self.subscriptions],
                writer_gid_seq=[g(p.writer) for p in self.publishers]))
        msg = t[PARTICIPANT_ENTITIES_INFO](gid=g(self.participant), node_entities_info_seq=nodes)
        self._write_raw(self._discovery_writer, msg, PARTICIPANT_ENTITIES_INFO)
        self._graph_dirty = False

    # -- data -------------------------------------------------------------------------------------------
    def _write_raw(self, writer: Any, msg: Any, typename: str) -> None:
        if self._raw is not None:
            data = self._msgs.serialize(msg, typename)
            data = data.ljust((len(data) + 3) & ~3, b"\0")  # DDS pads to 4 as DataWriter.write does
            ret = self._raw[0](writer._ref, data)
            if ret < 0:
                from cyclonedds.core import DDSException

                raise DDSException(ret, f"writing {typename}")
        else:
            from empose_ros.msgs.dds_types import to_dds

            writer.write(to_dds(msg, typename))

    def _write(self, pub: _DdsPublisher, msg: Any) -> None:
        if self._closed:
            return
        self._write_raw(pub.writer, msg, pub.typename)

    def _take(self, sub: _DdsSubscription) -> list:
        from cyclonedds.core import InstanceState, SampleState, ViewState

        raw = getattr(sub, "raw", False)
        if self._raw is not None:
            ret = self._raw[1](sub.reader._ref, SampleState.Any | ViewState.Any | InstanceState.Any, _TAKE_N)
            if isinstance(ret, int):
                return []
            out = []
            for data, info in ret:
                if not info.valid_data:
                    continue
                if raw:
                    out.append(bytes(data))
                    continue
                try:
                    out.append(self._msgs.deserialize(data, sub.typename))
                except InputError as exc:
                    self.logger.once(f"bad_cdr:{sub.topic}", f"undecodable sample on {sub.topic}: {exc}")
            return out
        from empose_ros.msgs.dds_types import from_dds

        msgs = [from_dds(s, sub.typename) for s in sub.reader.take(N=_TAKE_N)
                if getattr(getattr(s, "sample_info", None), "valid_data", True)]
        return [self._msgs.serialize(m, sub.typename) for m in msgs] if raw else msgs

    def _on_clock(self, msg: Any) -> None:
        self.clock._ns = int(msg.clock.sec) * NS_PER_S + int(msg.clock.nanosec)  # type: ignore[attr-defined]

    # -- executor ---------------------------------------------------------------------------------------
    def spin_once(self, timeout_s: float = 0.1) -> int:
        """Wait up to ``timeout_s`` for data or a due timer; run what is ready. Returns callbacks run."""
        now = time.monotonic()
        with self._lock:
            timers = [t for t in self._timers if not t.cancelled]
        wait = timeout_s
        if timers:
            wait = min(wait, max(0.0, min(t.due for t in timers) - now))
        if wait > 0:
            self._waitset.wait(int(wait * NS_PER_S))
        self._guard.set(False)
        ran = 0
        for sub in list(self.subscriptions):
            for msg in self._take(sub):
                sub.received += 1
                ran += 1
                self._run(sub.callback, msg, f"subscription {sub.topic}")
        now = time.monotonic()
        for t in timers:
            if t.cancelled or t.due > now:
                continue
            t.due += t.period_s
            if t.due < now - t.period_s:  # more than one period behind: skip, do not bunch ticks
                t.skipped += 1
                t.due = now + t.period_s
            ran += 1
            self._run(t.callback, None, "timer")
        return ran

    def _run(self, fn: Callable, arg: Any, what: str) -> None:
        try:
            fn() if arg is None else fn(arg)
        except Exception as exc:  # a callback bug must not stop the executor
            self.logger.once(f"callback_error:{what}", f"{what} callback raised {type(exc).__name__}: {exc}",
                             "error")

    def _loop(self) -> None:
        while not self._stop.is_set():
            self.spin_once(0.1)

    def start(self) -> None:
        """Run the executor on a background thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._loop, name=f"{self.node_name}-executor", daemon=True)
            self._thread.start()

    def shutdown(self) -> None:
        """Ask the executor (and :meth:`spin`) to stop; safe from signal handlers and other threads."""
        self._stop.set()
        try:
            self._guard.set(True)
        except Exception:
            pass

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def spin(self, timeout_s: float | None = None) -> None:
        """Start the executor thread and block until :meth:`shutdown` (or ``timeout_s``)."""
        self.start()
        end = None if timeout_s is None else time.monotonic() + timeout_s
        while not self._stop.is_set():
            left = 0.2 if end is None else min(0.2, end - time.monotonic())
            if left <= 0:
                break
            self._stop.wait(left)

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM call :meth:`shutdown` (main thread only)."""
        def handler(signum: int, frame: Any) -> None:
            self.logger.info(f"{signal.Signals(signum).name}: shutting down")
            self.shutdown()

        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def close(self) -> None:
        """Stop the executor, withdraw the node from the ROS graph and delete the DDS entities."""
        if self._closed:
            return
        self.shutdown()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout=5.0)
        try:
            self._publish_graph(include_node=False)
        except Exception:
            pass
        self._closed = True
        with self._lock:
            self.publishers.clear()
            self.subscriptions.clear()
            self._timers.clear()
        try:
            self.participant.__del__()  # dds_delete of the participant deletes every child entity
        except Exception:
            pass

    def stats(self) -> dict[str, Any]:
        """Counters: messages sent per topic, received per topic, skipped timer ticks."""
        return {"sent": {p.topic: p.count for p in self.publishers},
                "received": {s.topic: s.received for s in self.subscriptions},
                "timer_ticks_skipped": sum(t.skipped for t in self._timers)}
