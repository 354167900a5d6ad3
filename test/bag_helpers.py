"""Shared helpers of the bag tests: short tracker streams, message objects, third-party bag writers."""
from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

REPO = Path(__file__).resolve().parents[1]
DEMO_BAG = REPO / "bags" / "demo_9001"
TA = "empose_msgs/msg/TrackerArray"
BE = "empose_msgs/msg/BodyEstimate"


@functools.lru_cache(maxsize=2)
def demo_data(frames: int = 150) -> Any:
    """The first ``frames`` tracker / ground-truth rows of the shipped demo bag (and the bag data)."""
    from empose_ros.bag.reader import read_bag

    d = read_bag(DEMO_BAG)
    return d, d.trackers[:frames], d.gt[:frames]


def tracker_msg(row: Any) -> Any:
    """The rosbags TrackerArray of a decoded row."""
    from empose_ros.runtime import messages

    m = messages()
    poses = [m.pose_stamped(int(st), fid, p, q) for st, fid, p, q in
             zip(row.sensor_stamps_ns, row.pose_frame_ids, row.positions, row.quaternions)]
    return m.types[TA](header=m.header(row.stamp_ns, row.frame_id), frame=row.frame, names=list(row.names),
                       poses=poses, valid=np.asarray(row.valid, bool).copy(),
                       quality=np.asarray(row.quality, np.float32))


def estimate_msg(row: Any) -> Any:
    """The rosbags BodyEstimate of a decoded row."""
    from empose_ros.runtime import messages

    m = messages()
    return m.types[BE](header=m.header(row.stamp_ns, row.frame_id), model=row.model, betas=row.betas.copy(),
                       root_orientation=m.quaternion(row.root_orientation), body_pose=row.body_pose.copy(),
                       root_translation=m.Vector3(x=float(row.root_translation[0]), y=float(row.root_translation[1]),
                                                  z=float(row.root_translation[2])),
                       joint_names=list(row.joint_names), joint_positions=[m.point(p) for p in row.joint_positions],
                       valid=row.valid, invalid_reason=row.invalid_reason, confidence=row.confidence,
                       estimator=row.estimator, latency=m.duration(row.latency_ns), frame=row.frame)


def to_plain(obj: Any) -> Any:
    """A rosbags / mcap_ros2 message as nested plain Python (lists, floats) for comparisons."""
    if isinstance(obj, np.ndarray):
        return [to_plain(x) for x in obj.tolist()]
    if isinstance(obj, (list, tuple)):
        return [to_plain(x) for x in obj]
    if isinstance(obj, (bytes, bytearray)):
        return list(obj)
    if isinstance(obj, (bool, np.bool_)):
        return bool(obj)
    if isinstance(obj, (int, np.integer)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        return "nan" if np.isnan(obj) else float(obj)
    if isinstance(obj, str):
        return obj
    if hasattr(obj, "__dataclass_fields__"):  # rosbags
        fields = [k for k in obj.__dataclass_fields__ if k != "__msgtype__"]
    else:  # mcap_ros2's dynamic classes
        fields = list(getattr(obj, "__slots__", None) or [k for k in vars(obj) if not k.startswith("_")])
    return {k: to_plain(getattr(obj, k)) for k in fields}


def msg_dict(msg: Any) -> Any:
    """A rosbags message as nested dicts / lists that mcap_ros2's encoder takes."""
    if isinstance(msg, np.ndarray):
        return msg.tolist()
    if isinstance(msg, list):
        return [msg_dict(x) for x in msg]
    if hasattr(msg, "__dataclass_fields__"):
        return {k: msg_dict(getattr(msg, k)) for k in msg.__dataclass_fields__ if k != "__msgtype__"}
    return msg


def write_rosbags_bag(path: Path, rows: list, gt: list, storage: str, compression: str | None) -> Path:
    """A bag written by rosbags' own Writer (version 9): sqlite3 or MCAP, optionally compressed."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2.enums import CompressionFormat, CompressionMode

    from empose_ros.msgs.typestore import get_typestore

    store = get_typestore()
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    w = Writer(path, version=9, storage_plugin=plugin)
    if compression:
        w.set_compression(CompressionMode[compression.upper()], CompressionFormat.ZSTD)
    with w:
        ct = w.add_connection("/trackers", TA, typestore=store)
        cg = w.add_connection("/ground_truth/body", BE, typestore=store)
        for r, g in zip(rows, gt):
            w.write(ct, r.stamp_ns, store.serialize_cdr(tracker_msg(r), TA))
            w.write(cg, g.stamp_ns, store.serialize_cdr(estimate_msg(g), BE))
    return path


def write_mcap_ros2_bag(path: Path, rows: list, gt: list, compression: str) -> Path:
    """A plain ``.mcap`` file written by mcap-ros2-support (no metadata.yaml, no QoS), ``compression`` in
    none / lz4 / zstd."""
    from mcap.writer import CompressionType
    from mcap_ros2.writer import Writer

    from empose_ros.bag.rosbag2 import message_definition

    with open(path, "wb") as f:
        w = Writer(f, compression=CompressionType[compression.upper()])
        st = w.register_msgdef(TA, message_definition(TA))
        sg = w.register_msgdef(BE, message_definition(BE))
        for r, g in zip(rows, gt):
            w.write_message("/trackers", st, msg_dict(tracker_msg(r)), log_time=r.stamp_ns, publish_time=r.stamp_ns)
            w.write_message("/ground_truth/body", sg, msg_dict(estimate_msg(g)), log_time=g.stamp_ns,
                            publish_time=g.stamp_ns)
        w.finish()
    return path
