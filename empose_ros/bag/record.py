"""``empose record``: record ROS 2 topics over the ROS-free Cyclone DDS runtime into a rosbag2 MCAP bag.

The recorder is a DDS node (``/empose_recorder``, visible to ``ros2 node list``) with one subscription per
topic, taking the samples as **raw CDR** (no decoding) and appending them to a
:class:`~empose_ros.bag.writer.BagWriter` with the receive time as log time:

* **lossless**: every subscription is reliable with keep-all history, so nothing a reliable publisher
  sends is dropped on the recorder's side (the publisher's own history must hold what is in flight: the
  empose nodes publish keep-last 10 by default; for long recordings at high rates raise the sensor's
  ``qos_depth``). A best-effort publisher does not match a reliable subscription: such topics record
  nothing (a warning at the end names the topics without messages);
* **latched topics** (``/tf_static``, ``robot_description``; any topic whose known QoS is transient
  local) are subscribed transient-local, so a recorder started late still gets their last sample;
* **offered QoS**: each topic is declared in the bag on its first message with the QoS its matched
  publishers offer (read from DDS discovery), so ``ros2 bag play`` re-latches what was latched;
* **frame counters**: on ``TrackerArray`` topics the recorder checks the device frame counter and reports
  gaps (frames the sensor never sent, or lost upstream) at the end;
* **stopping**: ``--duration`` or SIGINT / SIGTERM close the bag properly (summary, ``metadata.yaml``);
  after SIGKILL everything but the last open chunk (at most ``chunk_interval_s``, 1 s, of data) is
  recovered by ``empose bag recover``.
"""
from __future__ import annotations

import os
import struct
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from empose_core.errors import InputError
from empose_ros import qos as Q
from empose_ros.bag import rosbag2 as R
from empose_ros.bag.writer import DEFAULT_CHUNK_SIZE, BagWriter

NODE_NAME = "empose_recorder"


def parse_topics(items: Sequence[str] | None) -> list[R.TopicSpec]:
    """``--topics`` values -> topic specs: an empose topic name (``/trackers``, ``trackers``) or
    ``NAME:pkg/msg/Type`` for any type of the empose typestore (ROS 2 Jazzy + empose_msgs); None or empty =
    :data:`~empose_ros.bag.rosbag2.DEFAULT_RECORD_TOPICS`.

    Raises:
        InputError: an unknown topic without a type, an unknown type, a duplicate.
    """
    from empose_ros.msgs.typestore import get_typestore

    names = list(items or R.DEFAULT_RECORD_TOPICS)
    out: list[R.TopicSpec] = []
    seen: set[str] = set()
    for raw in names:
        for item in [x for x in str(raw).split(",") if x.strip()]:
            item = item.strip()
            name, _, typename = item.partition(":")
            name = name if name.startswith("/") else "/" + name
            if typename:
                if typename not in get_typestore().fielddefs:
                    raise InputError(f"--topics {item}: unknown message type {typename!r} (not in ROS 2 Jazzy or "
                                     "empose_msgs)")
                known = R.EMPOSE_TOPICS.get(name)
                qos = known.qos if known is not None and known.typename == typename else Q.DEFAULT
                spec = R.TopicSpec(name, typename, qos)
            elif name in R.EMPOSE_TOPICS:
                spec = R.EMPOSE_TOPICS[name]
            else:
                raise InputError(f"--topics {item}: not an empose topic; give its type as NAME:pkg/msg/Type "
                                 f"(empose topics: {', '.join(R.EMPOSE_TOPICS)})")
            if spec.name in seen:
                raise InputError(f"--topics: {spec.name} given twice")
            seen.add(spec.name)
            out.append(spec)
    return out


def subscription_qos(spec: R.TopicSpec) -> Q.QosSpec:
    """Reliable, keep-all; transient local for latched topics (matches reliable publishers of either
    durability: a transient-local reader needs a transient-local writer, so only latched topics use it)."""
    durability = Q.TRANSIENT_LOCAL if spec.qos.durability == Q.TRANSIENT_LOCAL else Q.VOLATILE
    return Q.QosSpec(history=Q.KEEP_ALL, reliability=Q.RELIABLE, durability=durability)


def tracker_frame_counter(data: bytes) -> int | None:
    """The ``frame`` field of a TrackerArray's CDR bytes without decoding the rest (None if not readable)."""
    try:
        if data[1] != 1:
            return None
        n = struct.unpack_from("<I", data, 12)[0]  # frame_id length after sec, nanosec
        off = 16 + n
        off += (-(off - 4)) % 8
        return struct.unpack_from("<Q", data, off)[0]
    except (struct.error, IndexError):
        return None


@dataclass
class TopicStats:
    messages: int = 0
    bytes: int = 0
    first_ns: int = 0
    last_ns: int = 0
    counter_gaps: int = 0
    last_counter: int | None = None


@dataclass
class RecordReport:
    """Summary of a recording."""

    path: Path
    seconds: float
    topics: dict[str, TopicStats] = field(default_factory=dict)
    silent: list[str] = field(default_factory=list)

    @property
    def messages(self) -> int:
        return sum(t.messages for t in self.topics.values())

    def lines(self) -> list[str]:
        out = [f"recorded {self.messages} messages in {self.seconds:.1f} s to {self.path}"]
        for name, st in sorted(self.topics.items()):
            rate = (st.messages - 1) / ((st.last_ns - st.first_ns) / 1e9) if st.messages > 1 and \
                st.last_ns > st.first_ns else 0.0
            gaps = f", {st.counter_gaps} frame(s) missing upstream (counter gaps)" if st.counter_gaps else ""
            out.append(f"  {name}: {st.messages} messages, {st.bytes / 1e6:.2f} MB, {rate:.1f} Hz{gaps}")
        if self.silent:
            out.append("  no messages on: " + ", ".join(self.silent) + " (no publisher, or a best-effort one)")
        return out


class Recorder:
    """Records topics from DDS into a bag (module docstring).

    Args:
        out: the bag directory to create.
        topics: topic specs (:func:`parse_topics`).
        domain_id: DDS domain (None = ``ROS_DOMAIN_ID`` or 0).
        compression, chunk_size, chunk_interval_s, fsync: :class:`~empose_ros.bag.writer.BagWriter` options.
        force: replace an existing ``out``.
        stream: where the DDS runtime logs (default stderr).
        listener: ``listener(topic, cdr_bytes, receive_ns)`` after every recorded message (on the DDS thread;
            keep it short), e.g. for a live view.
    """

    def __init__(self, out: str | os.PathLike, topics: Sequence[R.TopicSpec], *, domain_id: int | None = None,
                 compression: str = "zstd", chunk_size: int = DEFAULT_CHUNK_SIZE, chunk_interval_s: float = 1.0,
                 fsync: bool = False, force: bool = False, stream: Any = None, node_name: str = NODE_NAME,
                 listener: Any = None) -> None:
        from empose_ros.dds_runtime import DdsRuntime

        if not topics:
            raise InputError("record: no topics")
        self.specs = list(topics)
        self.writer = BagWriter(out, compression=compression, chunk_size=chunk_size,
                                chunk_interval_s=chunk_interval_s, fsync=fsync, overwrite=force,
                                custom_data={R.CUSTOM_SOURCE: "empose record"})
        try:
            self.runtime = DdsRuntime(node_name, {}, domain_id=domain_id, stream=stream)
        except BaseException:
            self.writer.close()
            import shutil

            shutil.rmtree(self.writer.path, ignore_errors=True)  # nothing was recorded: leave no empty bag
            raise
        self.stats: dict[str, TopicStats] = {s.name: TopicStats() for s in self.specs}
        self.listener = listener
        self._subs: dict[str, Any] = {}
        self._lock = threading.Lock()
        self.t_start = time.monotonic()
        self.closed = False
        for spec in self.specs:
            self._subs[spec.name] = self.runtime.create_raw_subscription(
                spec.name, spec.typename, self._callback(spec), subscription_qos(spec))

    def _offered(self, spec: R.TopicSpec) -> list[Q.QosSpec]:
        sub = self._subs.get(spec.name)
        try:
            reader = sub.reader
            found = [R.qos_from_cyclone(reader.get_matched_publication_data(h).qos)
                     for h in reader.get_matched_publications()]
        except Exception:
            found = []
        return found or [spec.qos]

    def _callback(self, spec: R.TopicSpec) -> Any:
        st = self.stats[spec.name]
        is_tracker = spec.typename == R.TRACKER_ARRAY

        def on_data(data: bytes) -> None:
            now = time.time_ns()
            with self._lock:
                if self.closed:
                    return
                if not self.writer.has_topic(spec.name):
                    self.writer.add_topic(spec.name, spec.typename, self._offered(spec))
                self.writer.write(spec.name, data, now)
            st.messages += 1
            st.bytes += len(data)
            st.first_ns = st.first_ns or now
            st.last_ns = now
            if is_tracker:
                c = tracker_frame_counter(data)
                if c is not None:
                    if st.last_counter is not None and c > st.last_counter + 1:
                        st.counter_gaps += c - st.last_counter - 1
                    st.last_counter = c
            if self.listener is not None:
                self.listener(spec.name, data, now)

        return on_data

    def run(self, duration_s: float | None = None, status: Any = None) -> RecordReport:
        """Record until SIGINT / SIGTERM (when :meth:`install_signal_handlers` was called), :meth:`stop` or
        ``duration_s``; then close the bag. ``status(report)`` is called about once a second."""
        end = None if duration_s is None else time.monotonic() + duration_s
        try:
            while not self.runtime.stopped:
                left = 1.0 if end is None else min(1.0, end - time.monotonic())
                if left <= 0:
                    break
                self.runtime.spin(left)  # starts the executor once; returns after `left` s or on shutdown
                if status is not None:
                    status(self.report())
        finally:
            self.close()
        return self.report()

    def install_signal_handlers(self) -> None:
        """SIGINT and SIGTERM stop the recording (the bag is closed properly)."""
        self.runtime.install_signal_handlers()

    def stop(self) -> None:
        self.runtime.shutdown()

    def report(self) -> RecordReport:
        return RecordReport(self.writer.path, time.monotonic() - self.t_start, dict(self.stats),
                            [n for n, s in self.stats.items() if s.messages == 0])

    def close(self) -> None:
        """Stop the DDS side (no callback runs afterwards), then close the bag. Idempotent."""
        if self.closed:
            return
        self.runtime.close()
        with self._lock:
            self.closed = True
            self.writer.close()


def status_line(report: RecordReport, stream: Any = None) -> None:
    """A one-line live view on a terminal: seconds, messages, MB, tracker rate."""
    stream = stream if stream is not None else sys.stderr
    mb = sum(t.bytes for t in report.topics.values()) / 1e6
    tr = report.topics.get("/trackers")
    rate = ""
    if tr is not None and tr.messages > 1 and tr.last_ns > tr.first_ns:
        rate = f", /trackers {(tr.messages - 1) / ((tr.last_ns - tr.first_ns) / 1e9):.0f} Hz"
    stream.write(f"\rrecording {report.seconds:6.1f} s: {report.messages} messages, {mb:.1f} MB{rate}   ")
    stream.flush()
