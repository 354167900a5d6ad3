"""Reading empose data from any rosbag2 bag (MCAP or sqlite3, any writer) with rosbags' ``AnyReader``.

:func:`read_bag` opens a bag directory (``metadata.yaml`` + storage files) or a single ``.mcap`` /
``.db3`` file, finds the tracker topic (``empose_msgs/msg/TrackerArray``), the ground truth (a
``BodyEstimate`` topic, default :data:`~empose_ros.bag.rosbag2.GROUND_TRUTH_TOPIC`), the action labels
and a recorded live estimate (``/body_estimate``), checks that the bag's ``TrackerArray`` definition is
this repository's (``msg_defs/msg/TrackerArray.msg``; compared by REP-2011 hash, so comments do not
matter), and decodes the messages with the fast path of :mod:`empose_ros.bag.cdr` (rosbags as the
fallback, e.g. for big-endian data).

Every problem is one :class:`~empose_core.errors.DataFileError` / :class:`~empose_core.errors.InputError`
line naming it: no such bag, a truncated or damaged file (with the recovery command), a bag without a
tracker topic (listing the topics it has), a tracker topic of an unknown or other type, a
``TrackerArray`` definition that differs from ours, messages that do not decode.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from empose_core.errors import DataFileError, InputError
from empose_ros.bag import rosbag2 as R
from empose_ros.bag.cdr import CdrError, EstimateRow, TrackerRow, decode_body_estimates, decode_tracker_arrays

LIVE_ESTIMATE_TOPIC = "/body_estimate"
STORAGE_SUFFIXES = (".mcap", ".db3")


@dataclass
class BagData:
    """What :func:`read_bag` found.

    Attributes:
        path: the bag as given; storage: ``'mcap'`` or ``'sqlite3'``.
        start_ns, end_ns: first / last message time of the whole bag (ns since the epoch).
        topics: topic -> ``(type, message count)`` of every topic in the bag.
        tracker_topic: the tracker topic used; trackers: its decoded messages in bag order;
            tracker_log_ns: ``(T,)`` their bag (receive) times, ns.
        undecodable: tracker messages that could not be decoded (skipped, counted).
        gt_topic: the ground-truth topic, or None; gt: its messages.
        actions: ``[(stamp_ns, action)]`` from :data:`~empose_ros.bag.rosbag2.ACTION_TOPIC`, in time order.
        live: decoded ``/body_estimate`` messages recorded from a live estimator (latency), may be empty.
        custom_data: ``metadata.yaml`` ``custom_data`` (empty if none).
        warnings: what was skipped or assumed.
    """

    path: Path
    storage: str
    start_ns: int
    end_ns: int
    topics: dict[str, tuple[str, int]]
    tracker_topic: str
    trackers: list[TrackerRow]
    tracker_log_ns: np.ndarray
    undecodable: int = 0
    gt_topic: str | None = None
    gt: list[EstimateRow] = field(default_factory=list)
    actions: list[tuple[int, str]] = field(default_factory=list)
    live: list[EstimateRow] = field(default_factory=list)
    custom_data: dict[str, str] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def duration_s(self) -> float:
        """Real-time length of the tracker stream (first to last stamp), seconds."""
        if len(self.trackers) < 2:
            return 0.0
        return (self.trackers[-1].stamp_ns - self.trackers[0].stamp_ns) / 1e9


def bag_storage_path(path: str | os.PathLike) -> Path:
    """The path to hand to rosbags: a bag directory with ``metadata.yaml``, a ``.mcap`` / ``.db3`` file, or a
    directory without ``metadata.yaml`` holding exactly one storage file (as ``ros2 bag`` accepts).

    Raises:
        DataFileError: nothing readable there.
    """
    p = Path(path).expanduser()
    if not p.exists():
        raise DataFileError(f"{p}: no such bag (expected a rosbag2 directory with metadata.yaml, or a .mcap or "
                            ".db3 file)")
    if p.is_dir():
        if (p / R.METADATA_FILE).is_file():
            return p
        files = sorted(f for f in p.iterdir() if f.suffix in STORAGE_SUFFIXES)
        if len(files) == 1:
            return files[0]
        if not files:
            raise DataFileError(f"{p}: not a bag (no metadata.yaml and no .mcap or .db3 file in it)")
        raise DataFileError(f"{p}: no metadata.yaml and {len(files)} storage files; give one of them or run "
                            f"'empose bag recover {p}'")
    if p.suffix not in STORAGE_SUFFIXES:
        raise DataFileError(f"{p}: not a bag file (expected .mcap or .db3, or a bag directory)")
    return p


def _damaged(path: Path, exc: BaseException) -> DataFileError:
    text = str(exc).strip().rstrip(".") or type(exc).__name__
    hint = (f"; if its recorder was killed, 'empose bag recover {path}' salvages every complete chunk"
            if "mcap" in str(path).lower() or path.is_dir() else "")
    return DataFileError(f"{path}: cannot read the bag, it is truncated or damaged ({text}){hint}")


def open_reader(path: str | os.PathLike) -> Any:
    """An opened rosbags ``AnyReader`` on the bag (close it with ``.close()``), with the empose typestore as
    the fallback for bags that carry no definitions.

    Raises:
        DataFileError: no such bag, or the bag cannot be read (the message says why).
    """
    from rosbags.highlevel import AnyReader

    from empose_ros.msgs.typestore import get_typestore

    p = bag_storage_path(path)
    try:
        reader = AnyReader([p], default_typestore=get_typestore())
        reader.open()
    except FileNotFoundError as exc:
        raise DataFileError(f"{p}: {exc}") from None
    except Exception as exc:  # rosbags' ReaderError / AnyReaderError / sqlite3 / struct errors
        msg = str(exc)
        if "hash mismatch" in msg:
            raise DataFileError(f"{p}: a type hash in the bag does not match the bag's own definition ({msg})") \
                from None
        if "definition" in msg.lower() or "msg" in type(exc).__name__.lower():
            raise DataFileError(f"{p}: the bag's message definitions cannot be parsed ({msg})") from None
        raise _damaged(p, exc) from None
    return reader


def _fields_text(store: Any, typename: str) -> str:
    try:
        return ", ".join(f"{n}" for n, _ in store.fielddefs[typename][1])
    except KeyError:
        return "?"


def check_tracker_definition(reader: Any, connection: Any) -> str | None:
    """Compare the bag's ``TrackerArray`` with this repository's.

    Returns:
        a warning text when the bag carries neither a definition nor a hash (ours is assumed), else None.

    Raises:
        InputError: the definition (or the recorded type hash) differs; the message names both field lists.
    """
    from empose_ros.msgs.typestore import get_typestore

    ours = R.type_hash(R.TRACKER_ARRAY)
    store = reader.typestore
    here = f"topic {connection.topic}"
    if R.TRACKER_ARRAY in store.fielddefs and connection.msgdef.data:
        try:
            theirs = store.hash_rihs01(R.TRACKER_ARRAY)
        except Exception as exc:
            raise InputError(f"{here}: the bag's {R.TRACKER_ARRAY} definition is incomplete ({exc})") from None
        if theirs != ours:
            raise InputError(
                f"{here}: the bag's {R.TRACKER_ARRAY} definition differs from this empose's (msg_defs/msg/"
                f"TrackerArray.msg): fields ({_fields_text(store, R.TRACKER_ARRAY)}) vs ours "
                f"({_fields_text(get_typestore(), R.TRACKER_ARRAY)}), type hash {theirs[:20]}... vs {ours[:20]}...")
        return None
    if connection.digest:
        if connection.digest != ours:
            raise InputError(f"{here}: the bag records {R.TRACKER_ARRAY} with type hash {connection.digest[:20]}..., "
                             f"this empose's definition has {ours[:20]}...: the definitions differ")
        return None
    return f"{here}: the bag carries no definition or type hash of {R.TRACKER_ARRAY}; this empose's is assumed"


def _decode_all(reader: Any, connection: Any, decode_many: Callable[[list[bytes]], list], convert: Callable[[Any], Any],
                progress: Callable[[int], None] | None) -> tuple[list, list[int], int, str | None]:
    """Decode every message of ``connection``: the fast batched path, rosbags for what it cannot decode."""
    raws, times = [], []
    for k, (conn, t, raw) in enumerate(reader.messages(connections=[connection])):
        raws.append(bytes(raw))
        times.append(int(t))
        if progress is not None and k % 512 == 0:
            progress(k)
    rows, kept, bad, first_error = [], [], 0, None
    for raw, t, row in zip(raws, times, decode_many(raws)):
        if isinstance(row, CdrError):
            try:
                row = convert(reader.deserialize(raw, connection.msgtype))
            except Exception as exc2:  # counted; the caller decides whether that is fatal
                bad += 1
                first_error = first_error or f"{row}; rosbags: {exc2}"
                continue
        rows.append(row)
        kept.append(t)
    return rows, kept, bad, first_error


def _tracker_row(msg: Any) -> TrackerRow:
    s = len(msg.poses)
    return TrackerRow(
        msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.header.frame_id, int(msg.frame),
        tuple(msg.names),
        np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses]).reshape(s, 3),
        np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                  for p in msg.poses]).reshape(s, 4),
        np.asarray(msg.valid, dtype=bool).reshape(-1),
        np.array([p.header.stamp.sec * 1_000_000_000 + p.header.stamp.nanosec for p in msg.poses], np.int64),
        tuple(p.header.frame_id for p in msg.poses), np.asarray(msg.quality, np.float32).reshape(-1))


def _estimate_row(msg: Any) -> EstimateRow:
    o, t = msg.root_orientation, msg.root_translation
    return EstimateRow(
        msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec, msg.header.frame_id, msg.model,
        np.asarray(msg.betas, np.float32), np.array([o.x, o.y, o.z, o.w]), np.asarray(msg.body_pose, np.float32),
        np.array([t.x, t.y, t.z]), tuple(msg.joint_names),
        np.array([[p.x, p.y, p.z] for p in msg.joint_positions]).reshape(-1, 3), bool(msg.valid),
        msg.invalid_reason, float(msg.confidence), msg.estimator,
        msg.latency.sec * 1_000_000_000 + msg.latency.nanosec, int(msg.frame))


def _pick_tracker_topic(reader: Any, topic: str | None, path: Path) -> Any:
    conns = reader.connections
    if topic is not None:
        hits = [c for c in conns if c.topic == topic]
        if not hits:
            raise InputError(f"{path}: no topic {topic!r} in the bag (topics: {sorted({c.topic for c in conns})})")
        c = hits[0]
        if c.msgtype != R.TRACKER_ARRAY:
            known = c.msgtype in reader.typestore.fielddefs
            raise InputError(f"{path}: topic {topic} has type {c.msgtype}"
                             f"{'' if known else ' (an unknown message type)'}; bag-eval needs {R.TRACKER_ARRAY}")
        return c
    trackers = [c for c in conns if c.msgtype == R.TRACKER_ARRAY]
    if not trackers:
        listing = ", ".join(f"{c.topic} ({c.msgtype}"
                            f"{'' if c.msgtype in reader.typestore.fielddefs else ', unknown type'})"
                            for c in sorted(conns, key=lambda c: c.topic)) or "none"
        raise InputError(f"{path}: no tracker topic: the bag has no {R.TRACKER_ARRAY} messages "
                         f"(topics: {listing}); record /trackers from the empose sensor node")
    names = sorted({c.topic for c in trackers})
    if len(names) > 1:
        if "/trackers" in names:
            return next(c for c in trackers if c.topic == "/trackers")
        raise InputError(f"{path}: several tracker topics {names}; choose one with --topic")
    return trackers[0]


def read_bag(path: str | os.PathLike, tracker_topic: str | None = None, gt_topic: str | None = None,
             progress: Callable[[int, int], None] | None = None) -> BagData:
    """Read the tracker stream (and ground truth, actions, a recorded live estimate) of a bag.

    Args:
        path: bag directory, ``.mcap`` or ``.db3`` file.
        tracker_topic: the ``TrackerArray`` topic (default: the only one, or ``/trackers``).
        gt_topic: the ground-truth ``BodyEstimate`` topic (default :data:`~empose_ros.bag.rosbag2.GROUND_TRUTH_TOPIC`
            if the bag has it; a named topic must exist).
        progress: called with (messages read, total tracker messages).

    Raises:
        DataFileError: no such bag, damaged / truncated storage, undecodable tracker messages.
        InputError: no tracker topic, a tracker topic of another or unknown type, a ``TrackerArray``
            definition that differs from ours, an unknown ``gt_topic``.
    """
    p = bag_storage_path(path)
    reader = open_reader(p)
    try:
        return _read(reader, p, tracker_topic, gt_topic, progress)
    except (InputError, DataFileError):
        raise
    except Exception as exc:  # a storage error while iterating (e.g. a damaged chunk in the middle)
        raise _damaged(p, exc) from None
    finally:
        try:
            reader.close()
        except Exception:
            pass


def _storage_info(reader: Any) -> tuple[str, dict[str, str]]:
    """(``'mcap'`` or ``'sqlite3'``, ``custom_data``) of an opened AnyReader (rosbags internals, read defensively)."""
    kind, custom = "mcap", {}
    for r in getattr(reader, "readers", []):
        st = getattr(r, "storage", None)
        inner = list(getattr(st, "storages", None) or [st])
        if any("sqlite" in type(x).__name__.lower() for x in inner):
            kind = "sqlite3"
        meta = getattr(st, "metadata", None)
        if meta is not None and getattr(meta, "custom", None):
            custom.update({str(k): str(v) for k, v in meta.custom.items()})
    return kind, custom


def _read(reader: Any, p: Path, tracker_topic: str | None, gt_topic: str | None,
          progress: Callable[[int, int], None] | None) -> BagData:
    warnings: list[str] = []
    conns = reader.connections
    topics: dict[str, tuple[str, int]] = {}
    for c in conns:
        old = topics.get(c.topic, (c.msgtype, 0))
        topics[c.topic] = (c.msgtype, old[1] + int(c.msgcount))
    unknown = sorted({f"{c.topic} ({c.msgtype})" for c in conns if c.msgtype not in reader.typestore.fielddefs})
    if unknown:
        warnings.append(f"skipped topics of unknown message types: {', '.join(unknown)}")
    tc = _pick_tracker_topic(reader, tracker_topic, p)
    note = check_tracker_definition(reader, tc)
    if note:
        warnings.append(note)
    total = topics[tc.topic][1]
    cb = (lambda k: progress(k, total)) if progress is not None else None
    rows, times, bad, err = _decode_all(reader, tc, decode_tracker_arrays, _tracker_row, cb)
    if not rows:
        why = f"; the first error: {err}" if err else ""
        raise DataFileError(f"{p}: topic {tc.topic} has no decodable {R.TRACKER_ARRAY} message "
                            f"({bad} undecodable{why})")
    if bad:
        warnings.append(f"{bad} tracker message(s) could not be decoded and were skipped ({err})")
    storage, custom = _storage_info(reader)

    def find(name: str, typename: str) -> Any:
        hit = [c for c in conns if c.topic == name]
        if not hit:
            return None
        if hit[0].msgtype != typename:
            warnings.append(f"topic {name} has type {hit[0].msgtype}, expected {typename}: ignored")
            return None
        return hit[0]

    gt_name = gt_topic or R.GROUND_TRUTH_TOPIC
    gtc = find(gt_name, R.BODY_ESTIMATE)
    if gt_topic is not None and gtc is None:
        raise InputError(f"{p}: no {R.BODY_ESTIMATE} topic {gt_topic!r} for the ground truth "
                         f"(topics: {sorted(topics)})")
    gt: list[EstimateRow] = []
    if gtc is not None:
        gt, _, gbad, gerr = _decode_all(reader, gtc, decode_body_estimates, _estimate_row, None)
        if gbad:
            warnings.append(f"{gbad} ground-truth message(s) could not be decoded ({gerr})")
    live: list[EstimateRow] = []
    lc = find(LIVE_ESTIMATE_TOPIC, R.BODY_ESTIMATE)
    if lc is not None:
        live, _, _, _ = _decode_all(reader, lc, decode_body_estimates, _estimate_row, None)
    actions: list[tuple[int, str]] = []
    ac = find(R.ACTION_TOPIC, R.STRING)
    if ac is not None:
        for conn, t, raw in reader.messages(connections=[ac]):
            try:
                actions.append((int(t), str(reader.deserialize(raw, conn.msgtype).data)))
            except Exception:
                warnings.append(f"an undecodable message on {R.ACTION_TOPIC} was skipped")
        actions.sort()
    return BagData(path=p, storage=storage, start_ns=int(reader.start_time), end_ns=int(reader.end_time),
                   topics=topics, tracker_topic=tc.topic, trackers=rows, tracker_log_ns=np.array(times, np.int64),
                   undecodable=bad, gt_topic=gtc.topic if gtc is not None else None, gt=gt, actions=actions,
                   live=live, custom_data=custom, warnings=warnings)


def bag_info(path: str | os.PathLike) -> dict[str, Any]:
    """``empose bag info``: storage, message count, duration, and per topic its type, count and offered QoS.

    Raises:
        DataFileError: no such bag, or it cannot be read.
    """
    from empose_ros.bag.rosbag2 import qos_from_profile

    p = bag_storage_path(path)
    reader = open_reader(p)
    try:
        storage, custom = _storage_info(reader)
        topics: dict[str, Any] = {}
        for c in sorted(reader.connections, key=lambda c: c.topic):
            qos = []
            for q in getattr(c.ext, "offered_qos_profiles", []) or []:
                spec = qos_from_profile({"history": q.history.name.lower(), "depth": q.depth,
                                         "reliability": q.reliability.name.lower(),
                                         "durability": q.durability.name.lower()})
                qos.append(spec.describe())
            t = topics.setdefault(c.topic, {"type": c.msgtype, "messages": 0, "qos": [], "type_hash": c.digest})
            t["messages"] += int(c.msgcount)
            t["qos"] += qos
        count = int(reader.message_count)
        duration = (reader.end_time - reader.start_time - 1) / 1e9 if count else 0.0
        return {"path": str(p), "storage": storage, "messages": count, "duration_s": max(duration, 0.0),
                "start_ns": int(reader.start_time) if count else 0, "topics": topics, "custom_data": custom}
    finally:
        reader.close()
