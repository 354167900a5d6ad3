"""The ROS-free Cyclone DDS runtime: ROS 2 naming and QoS, graph presence, and the sensor and estimator
nodes as separate processes (``python -m empose_core.cli.main node ...``) over real DDS on loopback.

Every test uses its own domain id and Cyclone restricted to the loopback interface (CYCLONEDDS_URI, lease
1 s), so nothing leaves the machine and parallel runs do not mix (ros-conventions.md §B5.2-B5.4).
The 60 s soak is marked slow; a 5 s version always runs. Latencies are printed, never asserted.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")
pytest.importorskip("cyclonedds")

from empose_ros import qos as Q  # noqa: E402
from empose_ros.dds_runtime import (DdsRuntime, dds_topic_name, domain_id_from_env, loopback_config,  # noqa: E402
                                    to_cyclone_qos)
from empose_ros.msgs.typestore import type_hash  # noqa: E402
from empose_ros.runtime import NS_PER_S, messages  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DOMAIN_BASE = 60 + (os.getpid() % 8) * 4  # one block of ids per test process (0-101 stay safe)
LOOPBACK = loopback_config(lease_duration_s=1.0)
os.environ["CYCLONEDDS_URI"] = LOOPBACK  # before any participant of this process

TRACKER = "empose_msgs/msg/TrackerArray"
ESTIMATE = "empose_msgs/msg/BodyEstimate"
OUTPUTS = {  # topic: (type, reader QoS)
    "/trackers": (TRACKER, Q.QosSpec(history=Q.KEEP_ALL)),
    "/body_estimate": (ESTIMATE, Q.QosSpec(history=Q.KEEP_ALL)),
    "/tf": ("tf2_msgs/msg/TFMessage", Q.TF),
    "/tf_static": ("tf2_msgs/msg/TFMessage", Q.TF_STATIC_LISTENER),
    "/joint_states": ("sensor_msgs/msg/JointState", Q.DEFAULT),
    "/robot_description": ("std_msgs/msg/String", Q.LATCHED),
    "/teleop/left_wrist": ("geometry_msgs/msg/PoseStamped", Q.DEFAULT),
    "/teleop/right_wrist": ("geometry_msgs/msg/PoseStamped", Q.DEFAULT),
    "/teleop/head": ("geometry_msgs/msg/PoseStamped", Q.DEFAULT),
    "/body_markers": ("visualization_msgs/msg/MarkerArray", Q.DEFAULT),
    "/trackers/poses": ("geometry_msgs/msg/PoseArray", Q.DEFAULT),
    "/diagnostics": ("diagnostic_msgs/msg/DiagnosticArray", Q.DEFAULT),
}


def wait_for(cond, timeout: float, what: str, step: float = 0.05) -> None:
    end = time.monotonic() + timeout
    while not cond():
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(step)


# ----------------------------------------------------------------------------------------------------------
# unit level


def test_names_qos_and_config(monkeypatch):
    assert dds_topic_name("/a/b") == "rt/a/b"
    with pytest.raises(Exception, match="resolved"):
        dds_topic_name("a")
    monkeypatch.setenv("ROS_DOMAIN_ID", "17")
    assert domain_id_from_env() == 17 and domain_id_from_env(3) == 3
    monkeypatch.setenv("ROS_DOMAIN_ID", "x")
    with pytest.raises(Exception, match="ROS domain id"):
        domain_id_from_env()
    with pytest.raises(Exception, match="out of range"):
        domain_id_from_env(233)
    from cyclonedds.core import Policy

    qos = to_cyclone_qos(Q.TF_STATIC, writer=True, user_data=b"typehash=x;")
    assert qos[Policy.Durability] == Policy.Durability.TransientLocal
    assert qos[Policy.History] == Policy.History.KeepLast(1)
    assert qos[Policy.DurabilityService].history == Policy.History.KeepLast(1)
    assert qos[Policy.WriterDataLifecycle] == Policy.WriterDataLifecycle(autodispose=False)
    assert qos[Policy.Userdata].data == b"typehash=x;"
    be = to_cyclone_qos(Q.SENSOR_DATA, writer=False)
    assert be[Policy.Reliability] == Policy.Reliability.BestEffort and Policy.WriterDataLifecycle not in be
    assert "<NetworkInterface name=\"lo\"/>" in LOOPBACK and "<LeaseDuration>1s" in LOOPBACK


def test_pubsub_graph_and_latching():
    """Two participants in this process: raw CDR pub/sub (bytes as rosbags makes them), a late transient-local
    reader gets the latched sample, and ros_discovery_info names the node with its writer's GID."""
    dom = DOMAIN_BASE
    a = DdsRuntime("talker", {}, namespace="ns", domain_id=dom, stream=open(os.devnull, "w"))
    b = DdsRuntime("listener", {}, domain_id=dom, stream=open(os.devnull, "w"))
    try:
        m = messages()
        got, raw = [], []
        pub = a.create_publisher("chatter", "std_msgs/msg/String", Q.DEFAULT)
        latched = a.create_publisher("/desc", "std_msgs/msg/String", Q.LATCHED)
        b.create_subscription("/ns/chatter", "std_msgs/msg/String", got.append, Q.DEFAULT)
        b.create_raw_subscription("/ns/chatter", "std_msgs/msg/String", raw.append, Q.SENSOR_DATA)
        assert pub.topic == "/ns/chatter"
        latched.publish(m.types["std_msgs/msg/String"](data="<robot/>"))
        b.start()
        wait_for(lambda: pub.subscription_count() == 2, 10, "the two subscriptions to match")
        wait_for(lambda: all(s.reader.get_subscription_matched_status().current_count == 1
                             for s in b.subscriptions), 10, "reader-side matches")
        for k in range(5):
            pub.publish(m.types["std_msgs/msg/String"](data=f"hello {k}"))
        wait_for(lambda: len(got) == 5 and len(raw) == 5, 10, "5 samples")
        assert [g.data for g in got] == [f"hello {k}" for k in range(5)]
        expect = m.serialize(m.types["std_msgs/msg/String"](data="hello 0"), "std_msgs/msg/String")
        assert raw[0].rstrip(b"\0") == expect.rstrip(b"\0") and raw[0][:4] == b"\x00\x01\x00\x00"
        late = []
        b.create_subscription("/desc", "std_msgs/msg/String", late.append, Q.LATCHED)
        wait_for(lambda: len(late) == 1, 10, "the latched sample for a late joiner")
        assert late[0].data == "<robot/>"

        # graph: read ros_discovery_info like the ROS graph cache (transient local, keep all)
        infos = []
        from cyclonedds.core import Policy

        from empose_ros.dds_runtime import PARTICIPANT_ENTITIES_INFO, ROS_DISCOVERY_TOPIC

        from cyclonedds.sub import DataReader

        r = DataReader(b.participant, b._topic(ROS_DISCOVERY_TOPIC, PARTICIPANT_ENTITIES_INFO),
                       qos=to_cyclone_qos(Q.QosSpec(history=Q.KEEP_ALL, durability=Q.TRANSIENT_LOCAL), writer=False))

        def read():
            from cyclonedds.core import InstanceState, SampleState, ViewState
            from cyclonedds._clayer import ddspy_take

            for data, info in ddspy_take(r._ref, SampleState.Any | ViewState.Any | InstanceState.Any, 64):
                if info.valid_data:
                    infos.append(m.deserialize(data, PARTICIPANT_ENTITIES_INFO))
            return any(n.node_name == "talker" for i in infos for n in i.node_entities_info_seq)

        wait_for(read, 10, "ros_discovery_info of the talker")
        node = [n for i in infos for n in i.node_entities_info_seq if n.node_name == "talker"][-1]
        assert node.node_namespace == "/ns"
        gids = {bytes(g.data) for g in node.writer_gid_seq}
        assert pub.writer.guid.bytes in gids and latched.writer.guid.bytes in gids
        # the endpoint USER_DATA carries the REP-2011 type hash
        sub = b.subscriptions[0]
        h = sub.reader.get_matched_publications()[0]
        data = sub.reader.get_matched_publication_data(h)
        assert data.qos[Policy.Userdata].data == f"typehash={type_hash('std_msgs/msg/String')};".encode()
        assert data.topic_name == "rt/ns/chatter" and data.type_name == "std_msgs::msg::dds_::String_"
    finally:
        a.close()
        b.close()


def test_dds_timers_and_sim_time():
    dom = DOMAIN_BASE + 1
    rt = DdsRuntime("clocked", {"use_sim_time": True}, domain_id=dom, stream=open(os.devnull, "w"))
    src = DdsRuntime("clock_source", {}, domain_id=dom, stream=open(os.devnull, "w"))
    try:
        ticks = []
        rt.create_timer(0.02, lambda: ticks.append(time.monotonic()))
        assert rt.clock.use_sim_time and rt.clock.now_ns() == 0
        pub = src.create_publisher("/clock", "rosgraph_msgs/msg/Clock", Q.DEFAULT)
        rt.start()
        wait_for(lambda: pub.subscription_count() == 1, 10, "/clock to match")
        m = messages()
        c = m.types["rosgraph_msgs/msg/Clock"](clock=m.time(42 * NS_PER_S + 7))
        wait_for(lambda: (pub.publish(c), rt.clock.now_ns() == 42 * NS_PER_S + 7)[1], 10, "the sim clock")
        wait_for(lambda: len(ticks) >= 10, 10, "timer ticks")
        assert 0.01 < float(np.median(np.diff(ticks))) < 0.05
    finally:
        rt.close()
        src.close()


def test_cli_errors_are_one_line(capsys):
    from empose_core.cli.main import main

    assert main(["node", "estimator", "--domain-id", str(DOMAIN_BASE + 1), "--duration", "0.1"]) == 2
    err = capsys.readouterr().err
    assert "empose: error: parameter 'model': required" in err and "Traceback" not in err
    assert main(["node", "sensor", "--domain-id", str(DOMAIN_BASE + 1), "--param", "rat:=1"]) == 2
    assert "unknown parameter(s) ['rat']" in capsys.readouterr().err


# ----------------------------------------------------------------------------------------------------------
# the nodes as processes


@pytest.fixture(scope="module")
def smoke_checkpoint(tmp_path_factory):
    """The smoke checkpoint of ``empose train --config lgd_rnn_6_smoke`` (a few seconds)."""
    from empose_core.cli.main import main

    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["train", "--config", "lgd_rnn_6_smoke", "--out", str(out)]) == 0
    return out


class Pipeline:
    """Sensor and estimator node processes plus an observer in this process receiving every output."""

    def __init__(self, domain: int, checkpoint: Path, rate: float, sensor_params=(), estimator_params=()):
        self.domain = domain
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain), CYCLONEDDS_URI=LOOPBACK,
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""), OMP_NUM_THREADS="1")
        cmd = [sys.executable, "-m", "empose_core.cli.main", "node"]
        def params(items):
            return [a for p in items for a in ("--param", p)]

        # logs go to files, not pipes: a full pipe would block a node
        self.files = {k: tempfile.TemporaryFile("w+") for k in ("sensor", "estimator")}
        self.estimator = subprocess.Popen(cmd + ["estimator", *params([f"model:={checkpoint}", *estimator_params])],
                                          env=env, cwd=REPO, stdout=self.files["estimator"], stderr=subprocess.STDOUT)
        self.sensor = subprocess.Popen(cmd + ["sensor", *params([f"rate:={rate}", *sensor_params])], env=env,
                                       cwd=REPO, stdout=self.files["sensor"], stderr=subprocess.STDOUT)
        self.rt = DdsRuntime("empose_test_observer", {}, domain_id=domain, stream=open(os.devnull, "w"))
        self.m = messages()
        self.count = {t: 0 for t in OUTPUTS}
        self.last: dict[str, bytes] = {}
        self.tracker_frames: list[tuple[int, int]] = []   # (frame, stamp)
        self.estimates: list[tuple[int, int, int, bool]] = []  # (frame, stamp, receipt ns, valid)
        for topic, (typename, qos) in OUTPUTS.items():
            self.rt.create_raw_subscription(topic, typename, self._cb(topic, typename), qos)
        self.rt.start()

    def _cb(self, topic, typename):
        def f(data: bytes) -> None:
            now = time.time_ns()
            self.count[topic] += 1
            self.last[topic] = data
            if topic == "/trackers":
                msg = self.m.deserialize(data, typename)
                self.tracker_frames.append((msg.frame, msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec))
            elif topic == "/body_estimate":
                msg = self.m.deserialize(data, typename)
                self.estimates.append((msg.frame, msg.header.stamp.sec * NS_PER_S + msg.header.stamp.nanosec,
                                       now, bool(msg.valid)))
        return f

    def decoded(self, topic):
        return self.m.deserialize(self.last[topic], OUTPUTS[topic][0])

    def stop(self) -> tuple[int, int, str, str]:
        """SIGINT to the sensor, then (after the estimator drained) SIGTERM to the estimator."""
        self.sensor.send_signal(signal.SIGINT)
        rc_s = self.sensor.wait(20)
        # let the estimator drain its queue: until the last tracker frame has its estimate, or no
        # progress for 3 s (a busy CI machine can stall the estimator for longer than a frame burst)
        last = max((f for f, _ in self.tracker_frames), default=None)
        n, idle_since, end = len(self.estimates), time.monotonic(), time.monotonic() + 30
        while time.monotonic() < end and last is not None and last not in {e[0] for e in self.estimates}:
            if len(self.estimates) != n:
                n, idle_since = len(self.estimates), time.monotonic()
            elif time.monotonic() - idle_since > 3.0:
                break
            time.sleep(0.1)
        self.estimator.send_signal(signal.SIGTERM)
        rc_e = self.estimator.wait(20)
        return rc_s, rc_e, self.log("sensor"), self.log("estimator")

    def log(self, which: str) -> str:
        f = self.files[which]
        f.seek(0)
        return f.read()

    def kill(self) -> None:
        for p in (self.sensor, self.estimator):
            if p.poll() is None:
                p.kill()
                p.wait(10)
        self.rt.close()


def run_pipeline(checkpoint: Path, domain: int, seconds: float, rate: float = 120.0) -> dict:
    # reliable end to end with deep queues: no frame may be lost even when the 2-core machine is busy
    sensor = ["sim_actions:=arms", "sim_clip_s:=8.0", "sim_noise:=none", "qos_depth:=2000"]
    estimator = ["input_qos_reliability:=reliable", "input_qos_depth:=2000", "output_qos_depth:=2000",
                 "diagnostics_period:=0.5"]
    p = Pipeline(domain, checkpoint, rate, sensor, estimator)
    try:
        wait_for(lambda: len(p.estimates) > 0, 90, "the first body estimate")
        first_frame = p.estimates[0][0]
        time.sleep(seconds)
        rc_s, rc_e, out_s, out_e = p.stop()
        t_sensor_gone = time.monotonic()
        wait_for(lambda: p.rt.subscriptions[0].reader.get_subscription_matched_status().current_count == 0, 5,
                 "the observer to see the sensor's writer leave")
        gone_s = time.monotonic() - t_sensor_gone
        res = dict(p=p, rc=(rc_s, rc_e), out=(out_s, out_e), first_frame=first_frame, gone_s=gone_s)
        frames = [f for f, _ in p.tracker_frames if f >= first_frame]
        est = {f: (s, r, v) for f, s, r, v in p.estimates}
        res["frames"] = frames
        res["lost"] = [f for f in frames if f not in est]
        lat = np.array([(r - s) / 1e6 for f, (s, r, v) in est.items() if f >= first_frame])
        res["latency_ms"] = lat
        return res
    finally:
        p.kill()


def check_outputs(res: dict) -> None:
    p = res["p"]
    assert res["rc"] == (0, 0), res["out"]
    assert "Traceback" not in res["out"][0] + res["out"][1], res["out"]
    for topic in OUTPUTS:
        assert p.count[topic] > 0, f"nothing received on {topic}"
    # content of each output
    e = p.decoded("/body_estimate")
    assert e.valid and len(e.body_pose) == 63 and len(e.joint_positions) == 22 and e.estimator == "lgd_rnn"
    tr_stamps = dict(p.tracker_frames)
    assert all(tr_stamps.get(f, s) == s for f, s, _, _ in p.estimates)  # estimate stamp = tracker stamp
    tf = p.decoded("/tf")
    assert len(tf.transforms) == 23 and tf.transforms[0].child_frame_id == "empose/pelvis"
    st = p.decoded("/tf_static").transforms[0]
    assert (st.header.frame_id, st.child_frame_id) == ("em_source", "em_source_smpl")
    assert np.allclose([st.transform.rotation.x, st.transform.rotation.w], [0.5, 0.5])
    js = p.decoded("/joint_states")
    assert len(js.name) == len(js.position) == 63 and np.isfinite(js.position).all()
    assert p.decoded("/robot_description").data.startswith("<?xml") and "left_hip_x" in \
        p.decoded("/robot_description").data
    lw = p.decoded("/teleop/left_wrist")
    assert lw.header.frame_id == "em_source" and np.isfinite([lw.pose.position.x, lw.pose.orientation.w]).all()
    assert [mk.ns for mk in p.decoded("/body_markers").markers][:2] == ["empose_skeleton", "empose_joints"]
    assert len(p.decoded("/trackers").names) == 12 and len(p.decoded("/trackers/poses").poses) <= 12
    names = set()
    for _ in range(40):
        names |= {s.name for s in p.decoded("/diagnostics").status}
        if {"empose_sensor: trackers", "empose_estimator: input", "empose_estimator: estimate"} <= names:
            break
        time.sleep(0.05)
    assert {"empose_estimator: input", "empose_estimator: estimate"} <= names or "empose_sensor: trackers" in names
    # clean shutdown: both said so, the peers saw the writers leave quickly
    assert "SIGINT: shutting down" in res["out"][0] and "SIGTERM: shutting down" in res["out"][1]
    assert res["gone_s"] < 5.0


def report(res: dict, label: str) -> str:
    lat = res["latency_ms"]
    steady = lat[600:] if len(lat) > 1200 else lat  # after the first 5 s (start-up backlog)
    return (f"{label}: {len(res['frames'])} tracker frames, {len(res['lost'])} lost, end-to-end latency "
            f"(tracker stamp -> estimate received) p50 {np.percentile(lat, 50):.2f} ms, p99 "
            f"{np.percentile(lat, 99):.2f} ms, max {lat.max():.2f} ms; after the first 5 s p50 "
            f"{np.percentile(steady, 50):.2f} ms, p99 {np.percentile(steady, 99):.2f} ms")


def test_nodes_over_dds_short(smoke_checkpoint, capsys):
    res = run_pipeline(smoke_checkpoint, DOMAIN_BASE + 2, seconds=5.0)
    check_outputs(res)
    assert len(res["frames"]) >= 100  # ~600 at 120 Hz; far fewer only if the machine stalls
    assert res["lost"] == [], f"{len(res['lost'])} frames without an estimate: {res['lost'][:10]}"
    with capsys.disabled():
        print("\n" + report(res, "DDS 5 s, 12 sensors at 120 Hz"))


@pytest.mark.slow
def test_nodes_over_dds_soak(smoke_checkpoint, capsys):
    res = run_pipeline(smoke_checkpoint, DOMAIN_BASE + 3, seconds=60.0)
    check_outputs(res)
    assert len(res["frames"]) >= 60 * 120 * 0.95
    assert res["lost"] == [], f"{len(res['lost'])} frames without an estimate"
    with capsys.disabled():
        print("\n" + report(res, "DDS soak 60 s, 12 sensors at 120 Hz"))
