"""rosbag2 conventions (ROS 2 Jazzy) for bags written without ROS: metadata, QoS, definitions, topics.

What a Jazzy bag looks like (ros-conventions.md §3.1-3.3) and what this module produces:

* a bag is a **directory** ``NAME/`` with ``metadata.yaml`` and the storage file ``NAME_0.mcap``;
* ``metadata.yaml``: top key ``rosbag2_bagfile_information``, ``version: 9``, ``storage_identifier: mcap``,
  duration / starting time in nanoseconds, message counts, per topic ``topic_metadata`` with ``name``,
  ``type`` (``pkg/msg/Name``), ``serialization_format: cdr``, ``offered_qos_profiles`` (v9: a YAML list of
  dicts with string enums, infinite durations as ``sec: 9223372036, nsec: 854775807``) and
  ``type_description_hash`` (REP-2011 ``RIHS01_...``), ``files``, ``custom_data``, ``ros_distro``;
* in the MCAP file: profile ``ros2``; one schema per type, encoding ``ros2msg``, data = the full
  concatenated definition (the type's ``.msg`` text, then ``====`` separator lines and ``MSG: pkg/Name``
  blocks for every nested type); one channel per topic, encoding ``cdr``, metadata
  ``offered_qos_profiles`` (the same YAML as a string) and ``topic_type_hash``; a metadata record named
  ``rosbag2`` holding ``serialized_metadata`` (the same YAML as ``metadata.yaml``) and ``ROS_DISTRO``.

The **offered QoS** matters on replay: with none recorded, ``ros2 bag play`` offers reliable / volatile
depth 10, so a ``/tf_static`` or ``robot_description`` written without its transient-local QoS is lost
for late subscribers. :data:`EMPOSE_TOPICS` holds the QoS the empose nodes publish with.
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any, Iterable, Mapping

from empose_core.errors import InputError
from empose_ros import qos as Q

#: rosbag2 metadata version of ROS 2 Jazzy.
METADATA_VERSION = 9
#: What ``ros_distro`` says in bags written by empose.
ROS_DISTRO = "jazzy"
STORAGE_MCAP = "mcap"
SERIALIZATION = "cdr"
SCHEMA_ENCODING = "ros2msg"
METADATA_FILE = "metadata.yaml"
#: RMW_DURATION_INFINITE as rosbag2 writes it (sec, nsec).
INFINITE = {"sec": 9223372036, "nsec": 854775807}
_SEPARATOR = "=" * 80 + "\n"

TRACKER_ARRAY = "empose_msgs/msg/TrackerArray"
BODY_ESTIMATE = "empose_msgs/msg/BodyEstimate"
STRING = "std_msgs/msg/String"
#: Ground truth of synthetic bags: one BodyEstimate per tracker frame (same stamp and frame counter),
#: and the current action as a std_msgs/String whenever it changes.
GROUND_TRUTH_TOPIC = "/ground_truth/body"
ACTION_TOPIC = "/ground_truth/action"
#: ``custom_data`` keys empose writes (rosbag2 v9 keeps a free string map).
CUSTOM_SUBJECT = "empose.subject"
CUSTOM_SOURCE = "empose.source"


@dataclass(frozen=True)
class TopicSpec:
    """A topic as a bag records it: resolved name, ROS type and the publisher's (offered) QoS."""

    name: str
    typename: str
    qos: Q.QosSpec


def _topics() -> dict[str, TopicSpec]:
    out = Q.publisher_qos()  # the nodes' defaults: reliable, volatile, keep last 10
    rows = [
        ("/trackers", TRACKER_ARRAY, out),
        ("/trackers/poses", "geometry_msgs/msg/PoseArray", Q.DEFAULT),
        ("/body_estimate", BODY_ESTIMATE, out),
        ("/tf", "tf2_msgs/msg/TFMessage", Q.TF),
        ("/tf_static", "tf2_msgs/msg/TFMessage", Q.TF_STATIC),
        ("/joint_states", "sensor_msgs/msg/JointState", out),
        ("/robot_description", STRING, Q.LATCHED),
        ("/teleop/left_wrist", "geometry_msgs/msg/PoseStamped", out),
        ("/teleop/right_wrist", "geometry_msgs/msg/PoseStamped", out),
        ("/teleop/head", "geometry_msgs/msg/PoseStamped", out),
        ("/body_markers", "visualization_msgs/msg/MarkerArray", out),
        ("/diagnostics", "diagnostic_msgs/msg/DiagnosticArray", Q.DEFAULT),
        (GROUND_TRUTH_TOPIC, BODY_ESTIMATE, Q.DEFAULT),
        (ACTION_TOPIC, STRING, Q.DEFAULT),
    ]
    return {name: TopicSpec(name, t, q) for name, t, q in rows}


#: Every topic of the empose nodes (default names, root namespace) and of the synthetic ground truth.
EMPOSE_TOPICS: dict[str, TopicSpec] = _topics()
#: What ``empose record`` records by default: both nodes' outputs (not the ground truth).
DEFAULT_RECORD_TOPICS: tuple[str, ...] = tuple(n for n in EMPOSE_TOPICS if not n.startswith("/ground_truth"))
#: The estimator node's output topics (what ``bag-eval`` writes).
ESTIMATOR_TOPICS: tuple[str, ...] = ("/body_estimate", "/tf", "/tf_static", "/joint_states", "/robot_description",
                                     "/teleop/left_wrist", "/teleop/right_wrist", "/teleop/head", "/body_markers",
                                     "/diagnostics")


def qos_profile(spec: Q.QosSpec) -> dict[str, Any]:
    """The rosbag2 v9 ``offered_qos_profiles`` entry of a QoS (string enums, infinite durations)."""
    return {
        "history": spec.history,
        "depth": 0 if spec.history == Q.KEEP_ALL else int(spec.depth),
        "reliability": spec.reliability,
        "durability": spec.durability,
        "deadline": dict(INFINITE),
        "lifespan": dict(INFINITE),
        "liveliness": "automatic",
        "liveliness_lease_duration": dict(INFINITE),
        "avoid_ros_namespace_conventions": False,
    }


def qos_from_profile(d: Mapping[str, Any]) -> Q.QosSpec:
    """Inverse of :func:`qos_profile` (v9 strings or v8 integer enums); unknown values -> the defaults.

    Raises:
        InputError: not a mapping.
    """
    if not isinstance(d, Mapping):
        raise InputError(f"offered QoS profile: expected a mapping, got {type(d).__name__}")

    def pick(key: str, names: dict[int, str], default: str, allowed: tuple[str, ...]) -> str:
        v = d.get(key, default)
        if isinstance(v, int) and not isinstance(v, bool):
            v = names.get(v, default)
        v = str(v).lower()
        return v if v in allowed else default

    hist = pick("history", {1: Q.KEEP_LAST, 2: Q.KEEP_ALL}, Q.KEEP_LAST, Q.HISTORIES)
    rel = pick("reliability", {1: Q.RELIABLE, 2: Q.BEST_EFFORT}, Q.RELIABLE, Q.RELIABILITIES)
    dur = pick("durability", {1: Q.TRANSIENT_LOCAL, 2: Q.VOLATILE}, Q.VOLATILE, Q.DURABILITIES)
    try:
        depth = int(d.get("depth", 10))
    except (TypeError, ValueError):
        depth = 10
    depth = min(max(depth, 1), Q.MAX_DEPTH)
    return Q.QosSpec(history=hist, depth=depth, reliability=rel, durability=dur)


def qos_from_cyclone(qos: Any) -> Q.QosSpec:
    """The :class:`~empose_ros.qos.QosSpec` of a ``cyclonedds.core.Qos`` (a matched publisher's offer)."""
    from cyclonedds.core import Policy

    hist, rel, dur = Q.KEEP_LAST, Q.RELIABLE, Q.VOLATILE
    depth = 10
    try:
        h = qos[Policy.History]
        if h == Policy.History.KeepAll:
            hist = Q.KEEP_ALL
        else:
            depth = int(getattr(h, "depth", 10))
    except KeyError:
        pass
    try:
        rel = Q.BEST_EFFORT if qos[Policy.Reliability] == Policy.Reliability.BestEffort else Q.RELIABLE
    except KeyError:
        pass
    try:
        d = qos[Policy.Durability]
        dur = Q.TRANSIENT_LOCAL if d in (Policy.Durability.TransientLocal, Policy.Durability.Transient,
                                         Policy.Durability.Persistent) else Q.VOLATILE
    except KeyError:
        pass
    return Q.QosSpec(history=hist, depth=min(max(depth, 1), Q.MAX_DEPTH), reliability=rel, durability=dur)


def dump_yaml(obj: Any) -> str:
    """Block-style YAML as rosbag2 writes it (keys in the given order)."""
    import yaml

    return yaml.safe_dump(obj, default_flow_style=False, sort_keys=False, allow_unicode=True, width=1 << 16)


def qos_yaml(profiles: Iterable[Q.QosSpec]) -> str:
    """The ``offered_qos_profiles`` string of an MCAP channel (the v9 list as YAML; ``''`` if none)."""
    items = [qos_profile(p) for p in profiles]
    return dump_yaml(items).rstrip("\n") if items else ""


@functools.lru_cache(maxsize=64)
def message_definition(typename: str) -> str:
    """The full concatenated ``ros2msg`` definition of ``typename`` as rosbag2 stores it in MCAP schemas:
    the type's own definition (for ``empose_msgs`` the ``.msg`` file's text, comments included), then
    for every nested type a separator line of 80 ``=``, ``MSG: pkg/Name`` and its definition.

    Raises:
        InputError: the type is unknown to the empose typestore.
    """
    from empose_ros.msgs.typestore import CUSTOM_TYPES, get_typestore, load_msg_definitions

    store = get_typestore()
    if typename not in store.fielddefs:
        raise InputError(f"message type {typename!r} is not in the empose typestore (ROS 2 Jazzy + empose_msgs)")
    text, _ = store.generate_msgdef(typename, ros_version=2)
    if typename in CUSTOM_TYPES:
        own = load_msg_definitions()[typename].rstrip("\n") + "\n"
        rest = text.split(_SEPARATOR, 1)
        text = own + (_SEPARATOR + rest[1] if len(rest) > 1 else "")
    return text


def type_hash(typename: str) -> str:
    """REP-2011 hash ``RIHS01_<hex>`` of an empose-typestore type (:func:`empose_ros.msgs.typestore.type_hash`)."""
    from empose_ros.msgs.typestore import type_hash as _hash

    return _hash(typename)


@dataclass
class TopicCount:
    """One entry of ``topics_with_message_count``."""

    name: str
    typename: str
    qos: tuple[Q.QosSpec, ...]
    type_hash: str
    count: int


def metadata_dict(*, relative_path: str, start_ns: int, end_ns: int, topics: Iterable[TopicCount],
                  compression: str = "", custom_data: Mapping[str, str] | None = None) -> dict[str, Any]:
    """The ``metadata.yaml`` content of a one-file MCAP bag (rosbag2 v9 layout, Jazzy key order).

    Args:
        relative_path: the storage file name inside the bag directory (``NAME_0.mcap``).
        start_ns, end_ns: first and last message log time (ns since the epoch); both 0 for an empty bag.
        topics: the topics with their counts.
        compression: ``''``; MCAP chunk compression is not rosbag2 file/message compression (it is
            recorded in the MCAP file itself), so this stays empty as in Jazzy's MCAP plugin.
        custom_data: string map (None -> ``~``).
    """
    tlist = list(topics)
    total = sum(t.count for t in tlist)
    duration = max(0, end_ns - start_ns) if total else 0
    start = start_ns if total else 0
    return {"rosbag2_bagfile_information": {
        "version": METADATA_VERSION,
        "storage_identifier": STORAGE_MCAP,
        "duration": {"nanoseconds": int(duration)},
        "starting_time": {"nanoseconds_since_epoch": int(start)},
        "message_count": int(total),
        "topics_with_message_count": [
            {"topic_metadata": {"name": t.name, "type": t.typename, "serialization_format": SERIALIZATION,
                                "offered_qos_profiles": [qos_profile(q) for q in t.qos],
                                "type_description_hash": t.type_hash},
             "message_count": int(t.count)} for t in tlist],
        "compression_format": compression,
        "compression_mode": "",
        "relative_file_paths": [relative_path],
        "files": [{"path": relative_path, "starting_time": {"nanoseconds_since_epoch": int(start)},
                   "duration": {"nanoseconds": int(duration)}, "message_count": int(total)}],
        "custom_data": dict(custom_data) if custom_data else None,
        "ros_distro": ROS_DISTRO,
    }}
