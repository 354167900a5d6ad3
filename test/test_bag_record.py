"""``empose record`` over loopback DDS: a 12-sensor TrackerArray publisher at 240 Hz for 60 s is recorded with
zero lost messages (the one long test; ``EMPOSE_RECORD_SOAK_S`` shortens it for local runs), a latched
``/tf_static`` published before the recorder starts is recorded with its transient-local QoS, and after
SIGKILL ``empose bag recover`` gets back exactly the messages of every complete chunk.

Each test uses its own DDS domain and Cyclone on the loopback interface only (lease 1 s)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("cyclonedds")

from empose_ros import qos as Q  # noqa: E402
from empose_ros.dds_runtime import DdsRuntime, loopback_config  # noqa: E402
from empose_ros.runtime import messages  # noqa: E402

DOMAIN_BASE = 20 + (os.getpid() % 8) * 4  # 20..51: apart from test_dds_runtime's block
LOOPBACK = loopback_config(lease_duration_s=1.0)
os.environ["CYCLONEDDS_URI"] = LOOPBACK
SOAK_S = float(os.environ.get("EMPOSE_RECORD_SOAK_S", "60"))
RATE = 240.0
TA = "empose_msgs/msg/TrackerArray"
NAMES = ["head", "back", "left_upper_arm", "right_upper_arm", "left_lower_arm", "right_lower_arm", "left_upper_leg",
         "right_upper_leg", "left_lower_leg", "right_lower_leg", "left_foot", "right_foot"]
M = messages()


def _recorder(out: Path, domain: int, *extra: str) -> subprocess.Popen:
    env = dict(os.environ, CYCLONEDDS_URI=LOOPBACK)
    return subprocess.Popen([sys.executable, "-m", "empose_core.cli.main", "record", "--out", str(out), "--domain-id",
                             str(domain), "--topics", "/trackers,/tf_static", "--quiet", *extra],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _frame(k: int) -> object:
    stamp = time.time_ns()
    pos = np.array([[0.1 * i, 1.0, 0.001 * k] for i in range(12)])
    return M.types[TA](header=M.header(stamp, "em_source_smpl"), frame=k, names=NAMES,
                       poses=[M.pose_stamped(stamp, "em_source_smpl", pos[i], (0.0, 0.0, 0.0, 1.0)) for i in range(12)],
                       valid=np.ones(12, bool), quality=np.zeros(0, np.float32))


def _wait(cond, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.05)


def _publish(pub, n: int, stop_after: float | None = None) -> int:
    """Publish frames 0..n-1 at RATE (paced on a schedule); returns how many were sent."""
    t0 = time.monotonic()
    for k in range(n):
        d = t0 + k / RATE - time.monotonic()
        if d > 0:
            time.sleep(d)
        pub.publish(_frame(k))
        if stop_after is not None and time.monotonic() - t0 >= stop_after:
            return k + 1
    return n


def _setup(domain: int):
    rt = DdsRuntime("test_publisher", {}, domain_id=domain, stream=open(os.devnull, "w"))
    pub = rt.create_publisher("/trackers", TA, Q.QosSpec(history=Q.KEEP_ALL))
    static = rt.create_publisher("/tf_static", "tf2_msgs/msg/TFMessage", Q.TF_STATIC)
    from empose_ros.msgs.convert import StampedTransform, tf_message

    static.publish(tf_message([StampedTransform(time.time_ns(), "em_source", "em_source_smpl", np.zeros(3),
                                                np.array([0.5, 0.5, 0.5, 0.5]))]))
    return rt, pub


@pytest.mark.slow
def test_recorder_loses_nothing_at_240_hz_and_keeps_latched_topics(tmp_path):
    from empose_ros.bag.reader import bag_info, read_bag

    rt, pub = _setup(DOMAIN_BASE)
    out = tmp_path / "soak"
    rec = _recorder(out, DOMAIN_BASE)
    try:
        _wait(lambda: pub.subscription_count() >= 1, 30, "the recorder's subscription")
        time.sleep(1.0)  # reader-side match (ros-conventions §B5.3)
        n = int(SOAK_S * RATE)
        t0 = time.monotonic()
        sent = _publish(pub, n)
        took = time.monotonic() - t0
        time.sleep(1.5)
        rec.send_signal(signal.SIGINT)
        stdout, stderr = rec.communicate(timeout=60)
    finally:
        if rec.poll() is None:
            rec.kill()
        rt.close()
    assert rec.returncode == 0, stderr
    print(f"published {sent} frames in {took:.1f} s ({sent / took:.1f} Hz); recorder: {stdout.strip()}")
    data = read_bag(out)
    assert [r.frame for r in data.trackers] == list(range(sent)), "lost or reordered frames"
    assert data.undecodable == 0 and data.trackers[-1].positions[3, 2] == pytest.approx(0.001 * (sent - 1))
    info = bag_info(out)
    assert info["topics"]["/trackers"]["messages"] == sent
    assert info["topics"]["/tf_static"]["messages"] == 1  # latched, published before the recorder started
    assert info["topics"]["/tf_static"]["qos"] == ["reliable/transient_local/keep_last 1"]
    assert info["topics"]["/trackers"]["qos"] == ["reliable/volatile/keep_all"]  # the publisher's offer
    assert f"/trackers: {sent} messages" in stdout and "missing upstream" not in stdout


def _complete_chunk_messages(path: Path) -> int:
    """Messages in the complete chunks of a (cut) MCAP file, read independently of empose's recovery."""
    from mcap.records import Chunk, Message
    from mcap.stream_reader import StreamReader, breakup_chunk

    n = 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, emit_chunks=True, validate_crcs=True).records:
                if isinstance(rec, Chunk):
                    n += sum(isinstance(r, Message) for r in breakup_chunk(rec, validate_crc=True))
        except Exception:
            pass
    return n


def test_sigkill_leaves_everything_but_the_last_chunk(tmp_path, capsys):
    from empose_core.cli.main import main as cli
    from empose_ros.bag.reader import read_bag

    rt, pub = _setup(DOMAIN_BASE + 1)
    out = tmp_path / "killed"
    rec = _recorder(out, DOMAIN_BASE + 1, "--chunk-interval", "0.5", "--compression", "lz4")
    try:
        _wait(lambda: pub.subscription_count() >= 1, 30, "the recorder's subscription")
        time.sleep(1.0)
        sent = _publish(pub, 10**6, stop_after=5.0)
        rec.kill()  # SIGKILL: no handler runs, nothing is finished
        rec.wait(timeout=30)
    finally:
        if rec.poll() is None:
            rec.kill()
        rt.close()
    mcap = out / "killed_0.mcap"
    assert mcap.is_file() and not (out / "metadata.yaml").exists()
    assert cli(["bag-eval", str(out)]) == 2
    assert "empose bag recover" in capsys.readouterr().err
    in_chunks = _complete_chunk_messages(mcap)
    assert cli(["bag", "recover", str(out)]) == 0
    print(capsys.readouterr().out)
    data = read_bag(out)
    frames = [r.frame for r in data.trackers]
    # exactly the complete chunks (minus the one /tf_static message), in order from frame 0
    assert len(frames) + 1 == in_chunks and frames == list(range(len(frames)))
    # the open chunk held at most ~chunk-interval of data (generous bound for a loaded 2-core machine)
    print(f"sent {sent} frames, recovered {len(frames)}")
    assert sent - len(frames) <= 3.0 * RATE


def test_topic_parsing_and_counter_peek():
    from empose_core.errors import InputError
    from empose_ros.bag import rosbag2 as R
    from empose_ros.bag.record import parse_topics, subscription_qos, tracker_frame_counter

    specs = parse_topics(["/trackers,tf_static", "/chatter:std_msgs/msg/String"])
    assert [s.name for s in specs] == ["/trackers", "/tf_static", "/chatter"]
    assert subscription_qos(specs[1]).durability == Q.TRANSIENT_LOCAL
    assert subscription_qos(specs[0]).history == Q.KEEP_ALL
    assert [s.name for s in parse_topics(None)] == list(R.DEFAULT_RECORD_TOPICS)
    with pytest.raises(InputError, match="not an empose topic"):
        parse_topics(["/unknown"])
    with pytest.raises(InputError, match="unknown message type"):
        parse_topics(["/x:nope/msg/Nope"])
    with pytest.raises(InputError, match="twice"):
        parse_topics(["/trackers", "trackers"])
    for fid in ("", "a", "abcd", "em_source_smpl"):
        msg = _frame(123456789)
        msg.header.frame_id = fid
        assert tracker_frame_counter(M.serialize(msg, TA)) == 123456789
