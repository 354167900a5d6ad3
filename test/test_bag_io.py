"""Bags without ROS: the fast CDR path against rosbags, the rosbag2 MCAP writer (metadata v9, definitions,
type hashes, QoS), reading back with rosbags and with the mcap reader + mcap-ros2-support, third-party bags
(rosbags' writer: sqlite3 and MCAP, compressed or not; mcap-ros2-support: none / lz4 / zstd), recovery of a
cut file, the sample bags, and the one-line errors for bad bags."""
from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("mcap_ros2")

from bag_helpers import (BE, DEMO_BAG, TA, demo_data, estimate_msg, to_plain, tracker_msg,  # noqa: E402
                         write_mcap_ros2_bag, write_rosbags_bag)

from empose_core.cli.main import main as cli  # noqa: E402
from empose_ros import qos as Q  # noqa: E402
from empose_ros.bag import rosbag2 as R  # noqa: E402
from empose_ros.bag.cdr import (CdrBuilder, CdrError, Template, decode_body_estimate,  # noqa: E402
                                decode_body_estimates, decode_tracker_array, decode_tracker_arrays)
from empose_ros.bag.reader import read_bag  # noqa: E402
from empose_ros.bag.writer import BagWriter  # noqa: E402
from empose_ros.runtime import messages  # noqa: E402

M = messages()


def _random_tracker(rng, s=12, frame_id="em_source_smpl", names=None, quality=False):
    names = names or [f"sensor_{i}" for i in range(s)]
    pos = rng.normal(size=(s, 3))
    q = rng.normal(size=(s, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    valid = rng.random(s) > 0.3
    pos[~valid] = np.nan
    q[~valid] = np.nan
    st = int(rng.integers(0, 2**31 - 1)) * 1_000_000_000 + int(rng.integers(0, 10**9))
    qual = rng.random(s).astype(np.float32) if quality else np.zeros(0, np.float32)
    return M.types[TA](header=M.header(st, frame_id), frame=int(rng.integers(0, 2**63)), names=names,
                       poses=[M.pose_stamped(st + i, frame_id if i % 2 else "", pos[i], q[i]) for i in range(s)],
                       valid=valid, quality=qual)


def _cmp_tracker(row, msg):
    assert row.stamp_ns == msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
    assert row.frame == msg.frame and row.frame_id == msg.header.frame_id and list(row.names) == list(msg.names)
    pos = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in msg.poses]).reshape(-1, 3)
    quat = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                     for p in msg.poses]).reshape(-1, 4)
    np.testing.assert_array_equal(row.positions, pos)
    np.testing.assert_array_equal(row.quaternions, quat)
    np.testing.assert_array_equal(row.valid, np.asarray(msg.valid, bool))
    np.testing.assert_array_equal(row.quality, np.asarray(msg.quality, np.float32))
    assert list(row.pose_frame_ids) == [p.header.frame_id for p in msg.poses]


# ----------------------------------------------------------------------------------------------------------
# CDR fast path


@pytest.mark.parametrize("s,quality", [(12, False), (6, True), (1, False), (0, False), (5, True)])
def test_fast_decode_equals_rosbags(rng, s, quality):
    for k in range(5):
        msg = _random_tracker(rng, s, frame_id="x" * k, quality=quality)
        raw = M.serialize(msg, TA)
        _cmp_tracker(decode_tracker_array(raw), M.deserialize(raw, TA))
        assert CdrBuilder().header(msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec, msg.header.frame_id) \
            .bytes() == raw[:len(CdrBuilder().header(0, msg.header.frame_id).bytes())]


def test_batch_decode_equals_single_and_falls_back_per_message(rng):
    names = [f"n{i}" for i in range(12)]
    raws = [M.serialize(_random_tracker(rng, 12, names=names), TA) for _ in range(20)]
    odd = M.serialize(_random_tracker(rng, 12, names=[f"m{i}" for i in range(12)]), TA)  # same length, other names
    raws.append(odd)
    raws.append(raws[0][:-9])  # truncated
    out = decode_tracker_arrays(raws)
    for raw, row in zip(raws[:-1], out[:-1]):
        _cmp_tracker(row, M.deserialize(raw, TA))
    assert isinstance(out[-1], CdrError)
    d, rows, gt = demo_data()
    graws = [M.serialize(estimate_msg(g), BE) for g in gt[:20]]
    for raw, row in zip(graws, decode_body_estimates(graws)):
        one = decode_body_estimate(raw)
        for f in ("stamp_ns", "frame", "model", "estimator", "valid", "latency_ns"):
            assert getattr(row, f) == getattr(one, f)
        for f in ("betas", "body_pose", "root_orientation", "root_translation", "joint_positions"):
            np.testing.assert_array_equal(getattr(row, f), getattr(one, f))


def test_decode_refuses_other_layouts():
    with pytest.raises(CdrError, match="big-endian"):
        decode_tracker_array(b"\x00\x00\x00\x00" + bytes(64))
    with pytest.raises(CdrError):
        decode_tracker_array(M.serialize(M.types["std_msgs/msg/String"](data="hello"), "std_msgs/msg/String"))


def test_builder_and_template_bytes_equal_rosbags(rng):
    js = M.types["sensor_msgs/msg/JointState"]
    for n in (0, 1, 63):
        a = rng.normal(size=n)
        msg = js(header=M.header(123_456_789_012, "base"), name=[f"j{i}" for i in range(n)], position=a,
                 velocity=np.zeros(0), effort=np.zeros(0))
        b = CdrBuilder().header(123_456_789_012, "base").strings([f"j{i}" for i in range(n)]).seq_f64(a)
        assert b.seq_f64([]).seq_f64([]).bytes() == M.serialize(msg, "sensor_msgs/msg/JointState")
    # a template filled for 5 messages == 5 rosbags serializations
    stamps = np.array([5, 10**9 + 7, 3 * 10**9, 17, 2**31 * 10**9 - 1], dtype=np.int64)
    xs = rng.normal(size=(5, 7))
    tb = CdrBuilder().header(0, "teleop_frame", "h").f64s(np.zeros(7), "x")
    filled = Template(tb).fill(5, {"h.sec": stamps // 10**9, "h.nsec": stamps % 10**9, "x": xs})
    for k in range(5):
        ref = M.pose_stamped(int(stamps[k]), "teleop_frame", xs[k, :3], xs[k, 3:])
        assert filled[k] == M.serialize(ref, "geometry_msgs/msg/PoseStamped")


# ----------------------------------------------------------------------------------------------------------
# writer and reading back


def _write_small_bag(path: Path, rows, gt, **kw) -> Path:
    with BagWriter(path, **kw) as bag:
        bag.add_topic("/tf_static", "tf2_msgs/msg/TFMessage", [Q.TF_STATIC])
        bag.add_topic("/robot_description", "std_msgs/msg/String", [Q.LATCHED])
        bag.add_topic("/trackers", TA, [Q.publisher_qos()])
        bag.add_topic("/ground_truth/body", BE, [Q.DEFAULT])
        from empose_ros.msgs.convert import StampedTransform, serialize, tf_message

        bag.write("/tf_static", serialize(tf_message([StampedTransform(rows[0].stamp_ns, "em_source", "em_source_smpl",
                                                                      np.zeros(3), np.array([.5, .5, .5, .5]))]),
                                          "tf2_msgs/msg/TFMessage"), rows[0].stamp_ns)
        bag.write("/robot_description", CdrBuilder().string("<robot name='x'/>").bytes(), rows[0].stamp_ns)
        for r, g in zip(rows, gt):
            bag.write("/trackers", M.serialize(tracker_msg(r), TA), r.stamp_ns)
            bag.write("/ground_truth/body", M.serialize(estimate_msg(g), BE), g.stamp_ns)
    return path


def test_our_bags_read_back_identically_with_rosbags_and_mcap(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    d, rows, gt = demo_data()
    bag = _write_small_bag(tmp_path / "ours", rows[:60], gt[:60], compression="zstd", chunk_size=16 * 1024)
    meta = __import__("yaml").safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9 and meta["storage_identifier"] == "mcap" and meta["message_count"] == 122
    assert meta["relative_file_paths"] == ["ours_0.mcap"] and meta["ros_distro"] == "jazzy"
    tops = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert tops["/tf_static"]["topic_metadata"]["offered_qos_profiles"][0]["durability"] == "transient_local"
    assert tops["/robot_description"]["topic_metadata"]["offered_qos_profiles"][0]["depth"] == 1
    assert tops["/trackers"]["topic_metadata"]["type_description_hash"] == R.type_hash(TA)
    assert tops["/trackers"]["message_count"] == 60
    with AnyReader([bag]) as r:
        by_rosbags = [(c.topic, t, to_plain(r.deserialize(raw, c.msgtype))) for c, t, raw in r.messages()]
        qos = {c.topic: c.ext.offered_qos_profiles[0] for c in r.connections}
        assert qos["/tf_static"].durability.name == "TRANSIENT_LOCAL" and qos["/tf_static"].depth == 1
    with open(bag / "ours_0.mcap", "rb") as f:
        rd = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = rd.get_summary()
        assert rd.get_header().profile == "ros2"
        assert all(s.encoding == "ros2msg" and b"MSG: std_msgs/Header" in s.data for s in summary.schemas.values()
                   if s.name in (TA, BE))
        assert all("topic_type_hash" in c.metadata and "offered_qos_profiles" in c.metadata
                   for c in summary.channels.values())
        assert "transient_local" in next(c for c in summary.channels.values()
                                         if c.topic == "/tf_static").metadata["offered_qos_profiles"]
        by_mcap = [(c.topic, m.log_time, to_plain(dec))
                   for _, c, m, dec in rd.iter_decoded_messages(log_time_order=True)]
        meta_rec = [m for m in rd.iter_metadata() if m.name == "rosbag2"]
        assert meta_rec and "rosbag2_bagfile_information" in meta_rec[0].metadata["serialized_metadata"]
    key = lambda e: (e[1], e[0])  # noqa: E731
    assert len(by_rosbags) == len(by_mcap) == 122
    assert sorted(by_rosbags, key=key) == sorted(by_mcap, key=key)
    # and the content is what was written
    first = next(e[2] for e in sorted(by_rosbags, key=key) if e[0] == "/trackers")
    assert first == to_plain(tracker_msg(rows[0]))


def test_writer_refuses_misuse(tmp_path):
    from empose_core.errors import InputError

    bag = BagWriter(tmp_path / "b")
    bag.add_topic("/a", "std_msgs/msg/String")
    with pytest.raises(InputError, match="declared twice"):
        bag.add_topic("/a", "std_msgs/msg/String")
    with pytest.raises(InputError, match="not declared"):
        bag.write("/b", b"", 0)
    with pytest.raises(InputError, match="is not in the .*typestore"):
        bag.add_topic("/c", "nope_msgs/msg/Nope")
    bag.close()
    with pytest.raises(InputError, match="already exists"):
        BagWriter(tmp_path / "b")


@pytest.fixture(scope="module")
def estimator():
    from empose_ros.bag.evaluate import resolve_params
    from empose_ros.estimator_node import make_estimator

    p = resolve_params(None, {"calibration": str(DEMO_BAG / "9001_offsets.npz")}, None, 1)
    return make_estimator(p)


def _eval(path, estimator):
    from empose_ros.bag.evaluate import bag_eval

    return bag_eval(path, estimator=estimator, calibration=str(DEMO_BAG / "9001_offsets.npz"))


@pytest.mark.parametrize("writer,storage,compression", [
    ("ours", "mcap", "zstd"),
    ("rosbags", "sqlite3", None), ("rosbags", "sqlite3", "message"), ("rosbags", "sqlite3", "file"),
    ("rosbags", "mcap", None), ("rosbags", "mcap", "storage"),
    ("mcap_ros2", "mcap", "none"), ("mcap_ros2", "mcap", "lz4"), ("mcap_ros2", "mcap", "zstd"),
])
def test_bag_eval_reads_third_party_bags(tmp_path, estimator, writer, storage, compression):
    d, rows, gt = demo_data()
    if writer == "ours":
        path = _write_small_bag(tmp_path / "b", rows, gt, compression=compression)
    elif writer == "rosbags":
        path = write_rosbags_bag(tmp_path / "b", rows, gt, storage, compression)
    else:
        path = write_mcap_ros2_bag(tmp_path / "b.mcap", rows, gt, compression)
    res = _eval(path, estimator)
    ref = _reference(estimator)
    assert res.data.storage == storage and res.frames == len(rows)
    np.testing.assert_array_equal(res.results.joints, ref.results.joints)  # same input -> same estimate, exactly
    out = res.to_dict()
    assert out["frames"] == ref.to_dict()["frames"] > 100 and out["mpjpe_mm"] == ref.to_dict()["mpjpe_mm"]


_REF: dict = {}


def _reference(estimator):
    if "r" not in _REF:
        d, rows, gt = demo_data()
        tmp = Path(__import__("tempfile").mkdtemp())
        try:
            _REF["r"] = _eval(_write_small_bag(tmp / "ref", rows, gt, compression="none"), estimator)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)
    return _REF["r"]


# ----------------------------------------------------------------------------------------------------------
# recovery


def test_recover_a_cut_file_keeps_every_complete_chunk(tmp_path):
    from empose_ros.bag.reader import open_reader
    from empose_core.errors import DataFileError

    d, rows, gt = demo_data()
    bag = _write_small_bag(tmp_path / "b", rows, gt, compression="lz4", chunk_size=8 * 1024)
    data = (bag / "b_0.mcap").read_bytes()
    from mcap.reader import make_reader

    with open(bag / "b_0.mcap", "rb") as f:
        chunks = make_reader(f).get_summary().chunk_indexes
    assert len(chunks) > 5
    cut = chunks[4].chunk_start_offset + chunks[4].chunk_length // 2  # in the middle of the 5th chunk
    (bag / "b_0.mcap").write_bytes(data[:cut])
    (bag / "metadata.yaml").unlink()  # as a killed recorder leaves it
    with pytest.raises(DataFileError, match="truncated or damaged"):
        open_reader(bag / "b_0.mcap")
    assert cli(["bag", "recover", str(bag)]) == 0
    assert (bag / "b_0.mcap.damaged").is_file() and (bag / "metadata.yaml").is_file()
    rec = read_bag(bag)
    # every message of the first 4 chunks is back, in order, and nothing of the cut one
    n_before = sum(1 for t in rows if t.stamp_ns <= chunks[3].message_end_time)
    assert [r.frame for r in rec.trackers] == [r.frame for r in rows[:n_before]]
    assert rec.trackers[-1].stamp_ns <= chunks[3].message_end_time < rows[n_before].stamp_ns
    open_reader(bag).close()


# ----------------------------------------------------------------------------------------------------------
# sample bags


def test_sample_bags_are_small_and_described():
    from empose_ros.bag.sample import SAMPLE_BAGS, sample_bags_dir

    readme = (sample_bags_dir() / "README.md").read_text()
    noises = set()
    for name, kw in SAMPLE_BAGS.items():
        bag = sample_bags_dir() / name
        size = sum(f.stat().st_size for f in bag.iterdir())
        assert size < 4e6, f"{name}: {size / 1e6:.1f} MB"
        assert name in readme
        info = json.loads(_capture(["bag", "info", str(bag), "--json"]))
        assert set(info["topics"]) == {"/trackers", R.GROUND_TRUTH_TOPIC, R.ACTION_TOPIC}
        assert info["topics"][R.ACTION_TOPIC]["messages"] == len(kw["actions"])
        assert info["custom_data"][R.CUSTOM_SUBJECT] == name.split("_")[-1]
        assert (bag / f"{name.split('_')[-1]}_offsets.npz").is_file()
        noises.add(kw["noise"])
    assert "realistic_dropouts" in noises and len(SAMPLE_BAGS) >= 3


def _capture(argv):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert cli(argv) == 0
    return buf.getvalue()


# ----------------------------------------------------------------------------------------------------------
# bad input: one line naming the problem, exit 2


def _error(capsys, argv) -> str:
    assert cli(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    lines = [x for x in err if x.startswith("empose: error:")]
    assert len(lines) == 1 and "Traceback" not in "\n".join(err), err
    return lines[0]


def test_bad_bags_give_one_line_errors(tmp_path, capsys):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    d, rows, gt = demo_data()
    # missing
    assert "no such bag" in _error(capsys, ["bag-eval", str(tmp_path / "nope")])
    # truncated
    bag = _write_small_bag(tmp_path / "t", rows[:40], gt[:40], compression="none")
    f = bag / "t_0.mcap"
    f.write_bytes(f.read_bytes()[:-3000])
    msg = _error(capsys, ["bag-eval", str(bag)])
    assert "truncated or damaged" in msg and "empose bag recover" in msg
    # no tracker topics
    store = get_typestore(Stores.ROS2_JAZZY)
    w = Writer(tmp_path / "notrack", version=9, storage_plugin=StoragePlugin.MCAP)
    with w:
        c = w.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        w.write(c, 1, store.serialize_cdr(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    msg = _error(capsys, ["bag-eval", str(tmp_path / "notrack")])
    assert "no tracker topic" in msg and "/chatter (std_msgs/msg/String)" in msg
    # unknown message types: a Humble-style sqlite3 bag without message definitions
    odd = get_typestore(Stores.ROS2_JAZZY)
    odd.register(get_types_from_msg("float64[] readings\nuint32 count\n", "acme_msgs/msg/Trackers"))
    from empose_ros.msgs.typestore import get_typestore as ours

    def humble(path, with_trackers):
        w = Writer(path, version=8, storage_plugin=StoragePlugin.SQLITE3)
        with w:
            c = w.add_connection("/trackers" if not with_trackers else "/acme", "acme_msgs/msg/Trackers", typestore=odd)
            w.write(c, 1, odd.serialize_cdr(odd.types["acme_msgs/msg/Trackers"](readings=np.zeros(3), count=3),
                                            "acme_msgs/msg/Trackers"))
            if with_trackers:
                ct = w.add_connection("/trackers", TA, typestore=ours())
                for r in rows[:30]:
                    w.write(ct, r.stamp_ns, M.serialize(tracker_msg(r), TA))
        import sqlite3

        with sqlite3.connect(next(path.glob("*.db3"))) as db:
            db.execute("DELETE FROM message_definitions")
        return path

    msg = _error(capsys, ["bag-eval", str(humble(tmp_path / "unknown", False))])
    assert "no tracker topic" in msg and "/trackers (acme_msgs/msg/Trackers, unknown type)" in msg
    msg = _error(capsys, ["bag-eval", str(tmp_path / "unknown"), "--topic", "/trackers"])
    assert "acme_msgs/msg/Trackers (an unknown message type)" in msg and "empose_msgs/msg/TrackerArray" in msg
    # ... while an unknown topic beside the trackers is only skipped, with a warning naming it
    assert cli(["bag-eval", str(humble(tmp_path / "mixed", True)), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert "skipped topics of unknown message types: /acme (acme_msgs/msg/Trackers)" in err
    # a TrackerArray whose definition differs from ours
    other = get_typestore(Stores.ROS2_JAZZY)
    other.register(get_types_from_msg("std_msgs/Header header\nstring[] names\ngeometry_msgs/Pose[] poses\n", TA))
    w = Writer(tmp_path / "otherdef", version=9, storage_plugin=StoragePlugin.MCAP)
    with w:
        c = w.add_connection("/trackers", TA, typestore=other)
        w.write(c, 1, other.serialize_cdr(other.types[TA](header=other.types["std_msgs/msg/Header"](
            stamp=other.types["builtin_interfaces/msg/Time"](sec=1, nanosec=0), frame_id="x"), names=[], poses=[]), TA))
    msg = _error(capsys, ["bag-eval", str(tmp_path / "otherdef")])
    assert "definition differs" in msg and "header, names, poses" in msg
