"""The ROS node logic (sensor, estimator), its parameters, QoS, runtime, drivers and URDF, on the in-memory
runtime: every output topic with its content, bad-input handling, never NaN. No ROS or DDS needed."""
from __future__ import annotations

import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

pytest.importorskip("rosbags")

from empose_core.bodymodel import default_body_model  # noqa: E402
from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES, SMPL_BODY_PARENTS  # noqa: E402
from empose_core.errors import DataFileError, EmposeError, InputError  # noqa: E402
from empose_core.rotations import (axis_angle_to_matrix, matrix_to_quaternion,  # noqa: E402
                                   quaternion_to_matrix)
from empose_core.sensors import SENSOR_NAMES, VirtualSensors  # noqa: E402
from empose_ros import params as P  # noqa: E402
from empose_ros import qos as Q  # noqa: E402
from empose_ros import urdf as U  # noqa: E402
from empose_ros.drivers.base import (DriverFrame, DriverInfo, EndOfStream, TrackerDriver,  # noqa: E402
                                     load_driver, resample_stream)
from empose_ros.estimator_node import (SMPL_TO_REP103_QUATERNION, SMPL_TO_REP103_ROTATION,  # noqa: E402
                                       EstimatorNode)
from empose_ros.runtime import NS_PER_S, InMemoryRuntime, ManualClock, NodeLogger, resolve_topic  # noqa: E402
from empose_ros.sensor_node import SensorNode  # noqa: E402

RATE = 120.0
T0_NS = 1_700_000_000 * NS_PER_S


# ----------------------------------------------------------------------------------------------------------
# helpers


def tiny_streaming_estimator(sensors: str = "6"):
    """An untrained smoke-size LGD RNN in a StreamingEstimator (outputs are checked for form, not accuracy)."""
    from empose_core.models.config import ModelConfig
    from empose_core.models.estimator import build_estimator
    from empose_core.streaming import StreamingEstimator

    torch.manual_seed(0)
    cfg = ModelConfig(kind="lgd_rnn", sensors=sensors, rnn_hidden=16, hidden=16, num_blocks=1)
    return StreamingEstimator(build_estimator(cfg).eval(), threads=1, shape_warmup_s=0.05)


@pytest.fixture(scope="module")
def stream():
    """Virtual 12-sensor stream of a smooth random motion at 120 Hz: positions (T, 12, 3), quaternions
    (T, 12, 4) (x, y, z, w), SMPL frame."""
    frames = 48
    g = torch.Generator().manual_seed(3)
    t = torch.arange(frames, dtype=torch.float64)[:, None] / RATE
    phase = torch.rand(1, 66, generator=g)
    pose = 0.3 * torch.rand(1, 66, generator=g, dtype=torch.float64) * torch.sin(6.0 * t + phase)
    trans = torch.cat([0.2 * torch.sin(t), 0.95 + 0.0 * t, 0.3 * t], -1)
    vs = VirtualSensors(default_body_model(10), "12")
    with torch.no_grad():
        m = vs.measurements(pose.reshape(1, frames, 22, 3).float(), None, trans[None].float())
    q = matrix_to_quaternion(m.rotations[0].double()).numpy()
    return m.positions[0].double().numpy(), q


class ListDriver(TrackerDriver):
    """A paced driver replaying given frames (then EndOfStream)."""

    def __init__(self, positions, quaternions, valid=None, names=SENSOR_NAMES, rate=RATE):
        self.p, self.q = np.asarray(positions), np.asarray(quaternions)
        self.v = np.ones(self.p.shape[:2], bool) if valid is None else np.asarray(valid)
        self.names, self.rate, self.t, self.closed = tuple(names), rate, 0, False

    def open(self):
        return DriverInfo(self.names, self.rate, paced=True, description="list")

    def read_frame(self):
        if self.t >= len(self.p):
            raise EndOfStream("done")
        t = self.t
        self.t += 1
        return DriverFrame(self.p[t], self.q[t], self.v[t])

    def close(self):
        self.closed = True


def wire(sensor_rt: InMemoryRuntime, estimator_rt: InMemoryRuntime) -> None:
    """Deliver everything the sensor runtime publishes on /trackers to the estimator runtime."""
    orig = sensor_rt._publish

    def publish(pub, msg):
        orig(pub, msg)
        if pub.topic == "/trackers":
            estimator_rt.deliver("/trackers", sensor_rt.published["/trackers"][-1])

    sensor_rt._publish = publish


def tracker_msg(stamp_ns, frame, names, positions, quats, valid, frame_id="em_source_smpl"):
    """A TrackerArray built field by field (also for malformed messages the dataclasses would refuse)."""
    from empose_ros.runtime import messages

    m = messages()
    n = len(positions)
    poses = [m.pose_stamped(stamp_ns, frame_id, positions[i], quats[i]) for i in range(n)]
    return m.types["empose_msgs/msg/TrackerArray"](header=m.header(stamp_ns, frame_id), frame=frame,
                                                   names=list(names), poses=poses,
                                                   valid=np.asarray(valid, dtype=bool),
                                                   quality=np.zeros(0, np.float32))


def floats(msg, path="msg"):
    """Every float in a rosbags message (recursively) as (path, value) pairs."""
    out = []
    if isinstance(msg, float):
        return [(path, msg)]
    if isinstance(msg, np.ndarray):
        return [(path, float(v)) for v in msg.reshape(-1)] if msg.dtype.kind == "f" else []
    if isinstance(msg, (list, tuple)):
        for i, v in enumerate(msg):
            out += floats(v, f"{path}[{i}]")
        return out
    if hasattr(msg, "__dataclass_fields__"):
        for name in msg.__dataclass_fields__:
            if name != "__msgtype__":
                out += floats(getattr(msg, name), f"{path}.{name}")
    return out


def assert_no_nan(rt: InMemoryRuntime, skip=("/trackers",)) -> None:
    for topic, msgs in rt.published.items():
        if topic in skip:
            continue
        for k, m in enumerate(msgs):
            bad = [p for p, v in floats(m) if not math.isfinite(v)]
            assert not bad, f"{topic}[{k}] has non-finite {bad[:3]}"


def stamp(m) -> int:
    return m.header.stamp.sec * NS_PER_S + m.header.stamp.nanosec


def tf_world(transforms, root: str):
    """Compose a TF tree: child frame -> (R (3, 3), t (3,)) in ``root``."""
    edges = {tr.child_frame_id: tr for tr in transforms}
    out = {root: (np.eye(3), np.zeros(3))}

    def get(f):
        if f in out:
            return out[f]
        tr = edges[f]
        pr, pt = get(tr.header.frame_id)
        q = tr.transform.rotation
        r = quaternion_to_matrix(torch.tensor([q.x, q.y, q.z, q.w], dtype=torch.float64)).numpy()
        v = tr.transform.translation
        out[f] = (pr @ r, pt + pr @ np.array([v.x, v.y, v.z]))
        return out[f]

    for f in edges:
        get(f)
    return out


@pytest.fixture()
def pipeline(stream):
    """Sensor node (list driver) -> estimator node (tiny model), both in memory, sharing one clock."""
    pos, q = stream
    clock = ManualClock(T0_NS)
    srt = InMemoryRuntime("empose_sensor", {"rate": 0.0}, clock=clock)
    ert = InMemoryRuntime("empose_estimator", {"viz_rate": 0.0, "diagnostics_period": 0.1}, clock=clock)
    est = EstimatorNode(ert, estimator=tiny_streaming_estimator())
    sensor = SensorNode(srt, driver=ListDriver(pos, q))
    wire(srt, ert)
    return srt, ert, sensor, est


# ----------------------------------------------------------------------------------------------------------
# parameters, QoS, runtime


def test_params_defaults_and_validation(tmp_path):
    p = P.resolve(P.EstimatorParams, {"model": "x", "threads": "2", "viz_rate": 10, "publish_tf": "false"})
    assert (p.model, p.threads, p.viz_rate, p.publish_tf) == ("x", 2, 10.0, False)
    assert P.resolve(P.SensorParams, {"sensors": 6}).sensors == "6"  # YAML reads 6 as an int
    with pytest.raises(InputError, match=r"unknown parameter\(s\) \['rat'\]"):
        P.resolve(P.SensorParams, {"rat": 120})
    with pytest.raises(InputError, match="'rate'.*above the maximum"):
        P.resolve(P.SensorParams, {"rate": 5000})
    with pytest.raises(InputError, match="'qos_reliability'.*not one of"):
        P.resolve(P.SensorParams, {"qos_reliability": "sometimes"})
    with pytest.raises(InputError, match="'threads'.*integer"):
        P.resolve(P.EstimatorParams, {"threads": 1.5})
    with pytest.raises(InputError, match="tf_prefix.*urdf_frame_prefix"):
        P.resolve(P.EstimatorParams, {"tf_prefix": "a/", "urdf_frame_prefix": "a/"})
    with pytest.raises(InputError, match="file_path"):
        P.resolve(P.SensorParams, {"source": "file"})
    with pytest.raises(InputError, match="teleop_transform.*norm"):
        P.resolve(P.EstimatorParams, {"teleop_transform": "0 0 0 0 0 0 2"})
    assert P.parse_assignments(["rate:=120", "loop:=false", "sensors:=back,head", "frame_id:="]) == \
        {"rate": 120, "loop": False, "sensors": "back,head", "frame_id": ""}
    with pytest.raises(InputError, match="name:=value"):
        P.parse_assignments(["rate=120"])
    f = tmp_path / "p.yaml"
    f.write_text("/**:\n  ros__parameters:\n    rate: 60.0\n    loop: true\n"
                 "empose_sensor:\n  ros__parameters:\n    loop: false\n    nested:\n      key: 3\n"
                 "other:\n  ros__parameters:\n    rate: 1.0\n")
    assert P.load_params_file(f, "empose_sensor") == {"rate": 60.0, "loop": False, "nested.key": 3}
    with pytest.raises(DataFileError, match="p2.yaml"):
        P.load_params_file(tmp_path / "p2.yaml", "empose_sensor")
    table = P.markdown_table(P.EstimatorParams)
    for spec in P.param_specs(P.EstimatorParams):
        assert f"| `{spec.name}` |" in table and spec.description
    assert P.split_runtime_params({"use_sim_time": "true", "rate": 1}) == ({"rate": 1}, True)


def test_shipped_yaml_files_resolve():
    root = Path(__file__).resolve().parents[1] / "config"
    s = P.load_params_file(root / "sensor.yaml", P.SENSOR_NODE_NAME)
    e = P.load_params_file(root / "estimator.yaml", P.ESTIMATOR_NODE_NAME)
    assert P.resolve(P.SensorParams, P.split_runtime_params(s)[0]).source == "simulator"
    e = P.split_runtime_params(e)[0]
    assert P.resolve(P.EstimatorParams, e).tf_prefix == "empose/"
    # every parameter is listed, so the files document all of them
    assert set(s) - {"use_sim_time"} == {x.name for x in P.param_specs(P.SensorParams)}
    assert set(e) == {x.name for x in P.param_specs(P.EstimatorParams)}  # use_sim_time split off above


def test_docs_parameter_tables_are_current():
    """docs/ros.md carries the tables generated from params.py (regenerate them after changing a parameter)."""
    text = (Path(__file__).resolve().parents[1] / "docs" / "ros.md").read_text()
    assert P.markdown_table(P.SensorParams) in text and P.markdown_table(P.EstimatorParams) in text


def test_qos_profiles():
    assert (Q.DEFAULT.reliability, Q.DEFAULT.durability, Q.DEFAULT.depth) == ("reliable", "volatile", 10)
    assert (Q.SENSOR_DATA.reliability, Q.SENSOR_DATA.depth) == ("best_effort", 5)
    assert (Q.TF.depth, Q.TF_STATIC.depth, Q.TF_STATIC.durability) == (100, 1, "transient_local")
    assert Q.compatible(Q.DEFAULT, Q.SENSOR_DATA) and not Q.compatible(Q.SENSOR_DATA, Q.DEFAULT)
    assert Q.compatible(Q.TF_STATIC, Q.TF_STATIC_LISTENER) and not Q.compatible(Q.DEFAULT, Q.TF_STATIC_LISTENER)
    assert Q.DEFAULT.with_overrides(depth=3, reliability="best_effort").describe() == "best_effort/volatile/keep_last 3"
    with pytest.raises(InputError, match="depth"):
        Q.QosSpec(depth=0)


def test_logger_once_and_throttle():
    t = [0.0]
    lines = []
    log = NodeLogger(lambda lvl, txt: lines.append((lvl, txt)), repeat_s=10.0, monotonic=lambda: t[0])
    for _ in range(5):
        log.once("nan", "NaN pose")
    assert log.count("nan") == 5 and len(lines) == 1 and "further occurrences are counted" in lines[0][1]
    t[0] = 11.0
    log.once("nan", "NaN pose")
    assert len(lines) == 2 and "6 times in total" in lines[1][1]
    assert resolve_topic("a/b", "ns", "n") == "/ns/a/b" and resolve_topic("/tf", "ns", "n") == "/tf"
    assert resolve_topic("~/x", "", "n") == "/n/x"


def test_in_memory_timers():
    rt = InMemoryRuntime("n", {})
    hits = []
    rt.create_timer(0.1, lambda: hits.append(rt.clock.now_ns()))
    assert rt.advance(0.35) == 3
    assert np.allclose(np.diff(hits), 0.1 * NS_PER_S)


# ----------------------------------------------------------------------------------------------------------
# URDF


def test_urdf_fk_reproduces_body_joints():
    bm = default_body_model(10)
    g = torch.Generator().manual_seed(1)
    betas = torch.randn(10, generator=g).clamp(-2, 2)
    pose = 0.7 * torch.randn(4, 22, 3, generator=g)
    trans = torch.randn(4, 3, generator=g)
    out = bm.forward_joints(pose, betas[None].expand(4, 10), trans)
    text = U.urdf_for_betas(betas, bm)
    angles = U.joint_angles_from_pose(pose)
    assert angles.shape == (4, 63) and len(U.URDF_JOINT_NAMES) == 63
    import xml.etree.ElementTree as ET

    revolute = [j.get("name") for j in ET.fromstring(text).findall("joint") if j.get("type") == "revolute"]
    assert sorted(revolute) == sorted(U.URDF_JOINT_NAMES)
    for b in range(4):
        j = out.joints[b, :22].double().numpy()
        r = out.joint_rotations[b, :22].double().numpy()
        fk = U.urdf_forward_kinematics(text, dict(zip(U.URDF_JOINT_NAMES, angles[b])), r[0], j[0])
        for k, name in enumerate(SMPL_BODY_JOINT_NAMES[:22]):
            assert np.abs(fk[name][1] - j[k]).max() < 1e-5, name
            assert np.abs(fk[name][0] - r[k]).max() < 1e-5, name
    # link lengths follow the shape
    rest = U.rest_joints_for(betas, bm)
    off = U.link_offsets(rest)
    assert np.allclose(off[4], rest[4] - rest[1])
    assert not np.allclose(U.link_offsets(U.rest_joints_for(None, bm)), off)


def test_joint_angles_exact_for_random_rotations():
    g = torch.Generator().manual_seed(2)
    r = axis_angle_to_matrix(2.0 * torch.rand(50, 21, 3, generator=g, dtype=torch.float64) - 1.0)
    a = U.joint_angles(r)
    from empose_core.rotations import euler_to_matrix

    for j in range(1, 22):
        order = U.EULER_ORDERS[SMPL_BODY_JOINT_NAMES[j]]
        back = euler_to_matrix(torch.from_numpy(a[:, 3 * (j - 1):3 * j]), order)
        assert torch.allclose(back, r[:, j - 1], atol=1e-9)
    assert np.all(np.abs(a.reshape(50, 21, 3)[..., 1]) <= math.pi / 2 + 1e-9)


# ----------------------------------------------------------------------------------------------------------
# drivers


def test_resample_stream():
    p = torch.tensor([[[0.0, 0, 0]], [[1.0, 0, 0]], [[2.0, 0, 0]]])
    q = torch.tensor([[[0.0, 0, 0, 1]], [[0.0, 0, math.sin(0.5), math.cos(0.5)]], [[0.0, 0, 0, 1]]])
    v = torch.tensor([[True], [True], [False]])
    pos, quat, ok = resample_stream(p, q, v, 60.0, 120.0)
    assert pos.shape == (5, 1, 3) and np.allclose(pos[:, 0, 0], [0, 0.5, 1, 1.5, 2])
    assert np.allclose(quat[1, 0], [0, 0, math.sin(0.25), math.cos(0.25)])
    assert ok[:, 0].tolist() == [True, True, True, False, False]


def test_load_driver_errors():
    with pytest.raises(InputError, match="package.module:ClassName"):
        load_driver("nodots")
    with pytest.raises(InputError, match="cannot import"):
        load_driver("no_such_module_xyz:Driver")
    with pytest.raises(InputError, match="not a TrackerDriver"):
        load_driver("empose_ros.runtime:Runtime")
    d = load_driver("empose_ros.drivers.simulator:SimulatorDriver", {"actions": "arms"})
    assert d.actions == ["arms"]
    with pytest.raises(InputError, match="bad driver_config"):
        load_driver("empose_ros.drivers.simulator:SimulatorDriver", {"wrong": 1})


def test_simulator_driver_stream():
    from empose_ros.drivers.simulator import SimulatorDriver

    d = SimulatorDriver(sensors="6", rate=90.0, actions="arms,lunges", clip_s=4.0, seed=3, noise="none",
                        background=False, loop=False)
    info = d.open()
    assert info.paced and info.rate_hz == 90.0 and info.names == ("back", "head", "right_lower_arm",
                                                                  "right_lower_leg", "left_lower_arm",
                                                                  "left_lower_leg")
    frames = []
    with pytest.raises(EndOfStream):
        while True:
            frames.append(d.read_frame())
    d.close()
    assert len(frames) == 2 * 359  # two 4 s clips of 240 frames at 60 fps: floor(239 * 1.5) + 1 at 90 Hz
    p = np.stack([f.positions for f in frames])
    q = np.stack([f.quaternions for f in frames])
    assert np.allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-6)
    assert 1.0 < p[:, 1, 1].mean() < 2.2  # the head is above the ground (y up)
    step = np.linalg.norm(np.diff(p, axis=0), axis=-1).max()
    assert step < 0.05, f"jump of {step:.3f} m between frames (clip boundary not continuous?)"


def test_playback_driver(tmp_path, stream):
    from empose_core.data.empose_format import EmposeSequence, write_sequence

    pos, q = stream
    f = len(pos)
    rot = quaternion_to_matrix(torch.from_numpy(q)).float()
    masks = torch.ones(f, 12, dtype=torch.bool)
    masks[5, 3] = False
    seq = EmposeSequence(id="9001_arms_M", subject="9001", action="arms", sensor_pos=torch.from_numpy(pos).float(),
                         sensor_oris=rot, sensor_masks=masks, smpl_poses=torch.zeros(f, 66),
                         smpl_shape=torch.zeros(10), smpl_trans=torch.zeros(f, 3), offset_means=torch.zeros(12, 3),
                         offset_covs=torch.zeros(12, 3, 3), offset_r=torch.eye(3).repeat(12, 1, 1), fps=RATE)
    path = write_sequence(tmp_path / "9001_arms_M_clean.npz", seq)
    from empose_ros.drivers.playback import PlaybackDriver

    d = PlaybackDriver(str(path), sensors="12", loop=False)
    info = d.open()
    assert info.rate_hz == RATE and info.names == tuple(SENSOR_NAMES)
    frames = [d.read_frame() for _ in range(f)]
    with pytest.raises(EndOfStream):
        d.read_frame()
    assert np.allclose(frames[7].positions, pos[7], atol=1e-6)
    dots = np.abs((frames[7].quaternions * q[7]).sum(-1))
    assert np.allclose(dots, 1.0, atol=1e-5)
    assert not frames[5].valid[3] and frames[5].valid.sum() == 11
    with pytest.raises(DataFileError, match="no such"):
        PlaybackDriver(str(tmp_path / "missing.npz")).open()
    # the same file through the node's parameters, resampled to 60 Hz
    rt = InMemoryRuntime("empose_sensor", {"source": "file", "file_path": str(tmp_path), "rate": 60.0,
                                           "loop": False, "sensors": "6"})
    node = SensorNode(rt)
    assert node.rate == 60.0
    rt.advance(2.0)
    msgs = rt.messages("trackers")
    assert len(msgs) == (f - 1) // 2 + 1 and node.finished and list(msgs[0].names)[0] == "back"
    with pytest.raises(DataFileError, match="missing"):
        SensorNode(InMemoryRuntime("empose_sensor", {"source": "file", "file_path": str(tmp_path / "missing")}))


# ----------------------------------------------------------------------------------------------------------
# sensor node


def test_sensor_node_publishes_frames(stream):
    pos, q = stream
    valid = np.ones(pos.shape[:2], bool)
    valid[2, 5] = False
    rt = InMemoryRuntime("empose_sensor", {"viz_rate": 0.0, "diagnostics_period": 0.1}, clock=ManualClock(T0_NS))
    node = SensorNode(rt, driver=ListDriver(pos[:10], q[:10], valid[:10]))
    rt.advance(10 / RATE + 1e-6)
    msgs = rt.messages("trackers")
    assert len(msgs) == 10
    stamps = [stamp(m) for m in msgs]
    assert stamps[0] == T0_NS + round(NS_PER_S / RATE) and np.all(np.diff(stamps) > 0)
    assert [m.frame for m in msgs] == list(range(10))
    m = msgs[2]
    assert list(m.names) == list(SENSOR_NAMES) and m.header.frame_id == "em_source_smpl"
    got = np.array([[p.pose.position.x, p.pose.position.y, p.pose.position.z] for p in m.poses])
    gq = np.array([[p.pose.orientation.x, p.pose.orientation.y, p.pose.orientation.z, p.pose.orientation.w]
                   for p in m.poses])
    assert np.allclose(got[valid[2]], pos[2][valid[2]]) and np.allclose(gq[valid[2]], q[2][valid[2]])
    assert not m.valid[5] and np.isnan(got[5]).all()  # invalid sensors carry NaN (message convention)
    poses = rt.messages("trackers/poses")
    assert len(poses) == 10 and len(poses[2].poses) == 11
    rt.advance(0.2)  # EndOfStream: nothing more, no crash
    assert len(rt.messages("trackers")) == 10 and node.finished
    diag = rt.messages("/diagnostics")
    assert diag and diag[0].status[0].name == "empose_sensor: trackers"
    vals = dict((kv.key, kv.value) for kv in diag[-1].status[0].values)
    assert int(vals["frames_published"]) == 10 and diag[-1].status[0].message == "stream ended"
    assert any("end of the tracker stream" in t for _, t in rt.log)
    node.close()
    assert node.driver.closed


def test_sensor_node_bad_driver_frames_and_sim_time(stream):
    pos, q = stream
    p2 = pos[:3].copy()
    p2[1, 4] = np.nan
    q2 = q[:3].copy()
    q2[2, 0] *= 2.0
    clock = ManualClock(0, use_sim_time=True)  # no /clock yet
    rt = InMemoryRuntime("empose_sensor", {"use_sim_time": True, "publish_pose_array": False}, sim_clock=clock)
    SensorNode(rt, driver=ListDriver(p2, q2))
    rt.advance(1 / RATE + 1e-6)
    assert rt.messages("trackers") == [] and any("use_sim_time" in t for _, t in rt.log)
    clock.set_ns(5 * NS_PER_S)
    rt.advance(2 / RATE + 1e-6)
    msgs = rt.messages("trackers")
    assert len(msgs) == 2 and stamp(msgs[0]) == 5 * NS_PER_S and stamp(msgs[1]) == 5 * NS_PER_S + 1
    assert not msgs[0].valid[4] and not msgs[1].valid[0] and msgs[1].valid.sum() == 11
    assert rt.logger.count("bad_driver_reading") == 2


# ----------------------------------------------------------------------------------------------------------
# estimator node


def test_estimator_outputs(pipeline, stream):
    srt, ert, sensor, est = pipeline
    srt.advance(24 / RATE + 1e-6)
    ert.advance(0.0)
    trackers = srt.messages("trackers")
    estimates = ert.messages("body_estimate")
    assert len(trackers) == len(estimates) == 24
    assert [stamp(e) for e in estimates] == [stamp(t) for t in trackers]
    assert [e.frame for e in estimates] == [t.frame for t in trackers]
    valid = [e for e in estimates if e.valid]
    assert len(valid) >= 20
    e = valid[-1]
    assert e.header.frame_id == "em_source_smpl" and e.invalid_reason == "" and len(e.body_pose) == 63
    assert list(e.joint_names) == list(SMPL_BODY_JOINT_NAMES[:22]) and len(e.betas) == 10
    assert 0.0 <= e.confidence <= 1.0 and e.estimator == "lgd_rnn"
    joints = np.array([[p.x, p.y, p.z] for p in e.joint_positions])

    # /tf: one message per valid frame, every joint under its SMPL parent, same stamp
    tfs = ert.messages("/tf")
    assert len(tfs) == len(valid)
    tf = tfs[-1]
    assert {stamp(t) for t in tf.transforms} == {stamp(e)}
    children = [t.child_frame_id for t in tf.transforms]
    assert children[:22] == ["empose/" + n for n in SMPL_BODY_JOINT_NAMES[:22]]
    assert tf.transforms[0].header.frame_id == "em_source_smpl"
    assert tf.transforms[4].header.frame_id == "empose/" + SMPL_BODY_JOINT_NAMES[SMPL_BODY_PARENTS[4]]
    assert children[22] == "empose_urdf/pelvis" and len(children) == 23
    world = tf_world(tf.transforms, "em_source_smpl")
    for k, n in enumerate(SMPL_BODY_JOINT_NAMES[:22]):
        assert np.allclose(world["empose/" + n][1], joints[k], atol=1e-5), n

    # joint states + URDF reproduce the joints (FK of the URDF text)
    js = ert.messages("joint_states")
    assert len(js) == len(valid) and stamp(js[-1]) == stamp(e) and list(js[-1].name) == list(U.URDF_JOINT_NAMES)
    urdf = ert.messages("robot_description")[-1].data
    root = world["empose_urdf/pelvis"]
    fk = U.urdf_forward_kinematics(urdf, dict(zip(js[-1].name, js[-1].position)), root[0], root[1])
    tol = P.EstimatorParams().urdf_update_tolerance * 8  # the URDF is republished past this per link
    for k, n in enumerate(SMPL_BODY_JOINT_NAMES[:22]):
        assert np.abs(fk[n][1] - joints[k]).max() < tol, n

    # teleop targets: REP-103 em_source frame = alignment rotation applied to the SMPL-frame joints
    lw = ert.messages("teleop/left_wrist")[-1]
    assert lw.header.frame_id == "em_source" and stamp(lw) == stamp(e)
    k = SMPL_BODY_JOINT_NAMES.index("left_wrist")
    assert np.allclose([lw.pose.position.x, lw.pose.position.y, lw.pose.position.z],
                       SMPL_TO_REP103_ROTATION @ joints[k], atol=1e-6)
    assert len(ert.messages("teleop/head")) == len(ert.messages("teleop/right_wrist")) == len(valid)

    # static alignment: the SMPL up axis (y) is REP-103 up (z), SMPL forward (z) is REP-103 x
    assert ert.publishers["/robot_description"].qos == Q.LATCHED and ert.publishers["/tf_static"].qos == Q.TF_STATIC
    assert ert.subscriptions[0].qos == Q.SENSOR_DATA and ert.publishers["/tf"].qos == Q.TF
    assert all(e.latency.sec >= 0 for e in estimates)
    static = ert.messages("/tf_static")
    assert len(static) == 1
    st = static[0].transforms[0]
    assert (st.header.frame_id, st.child_frame_id) == ("em_source", "em_source_smpl")
    qq = st.transform.rotation
    assert np.allclose([qq.x, qq.y, qq.z, qq.w], SMPL_TO_REP103_QUATERNION)
    r = quaternion_to_matrix(torch.tensor([qq.x, qq.y, qq.z, qq.w], dtype=torch.float64)).numpy()
    assert np.allclose(r, SMPL_TO_REP103_ROTATION)
    assert np.allclose(r @ [0, 1, 0], [0, 0, 1]) and np.allclose(r @ [0, 0, 1], [1, 0, 0]) \
        and np.allclose(r @ [1, 0, 0], [0, 1, 0])

    # markers: skeleton segments, joints, sensors
    mk = ert.messages("body_markers")[-1]
    assert [m.ns for m in mk.markers] == ["empose_skeleton", "empose_joints", "empose_sensors"]
    assert len(mk.markers[0].points) == 42 and len(mk.markers[2].points) == 12

    # diagnostics
    ert.advance(0.1)
    d = ert.messages("/diagnostics")[-1]
    names = [s.name for s in d.status]
    assert names == ["empose_estimator: input", "empose_estimator: estimate"]
    assert_no_nan(ert)


def test_estimator_invalid_frames_publish_no_pose(stream):
    pos, q = stream
    ert = InMemoryRuntime("empose_estimator", {"viz_rate": 0.0})
    EstimatorNode(ert, estimator=tiny_streaming_estimator())
    valid = np.ones(12, bool)
    valid[0] = False  # the back sensor (root proxy) missing from the start: no reference frame
    ert.deliver("/trackers", tracker_msg(T0_NS, 0, SENSOR_NAMES, pos[0], q[0], valid))
    e = ert.messages("body_estimate")[-1]
    assert not e.valid and e.invalid_reason.startswith("no_reference") and len(e.joint_positions) == 0
    assert ert.messages("/tf") == [] and ert.messages("teleop/left_wrist") == [] and ert.messages("joint_states") == []
    assert_no_nan(ert)


def test_estimator_bad_input_never_crashes_never_nan(stream):
    pos, q = stream
    ert = InMemoryRuntime("empose_estimator", {"viz_rate": 0.0})
    node = EstimatorNode(ert, estimator=tiny_streaming_estimator())
    dt = NS_PER_S // 120
    ok = np.ones(12, bool)
    sent = [0]

    def send(t_ns, names=SENSOR_NAMES, p=None, qq=None, v=None, frame=None, fid="em_source_smpl"):
        k = sent[0] % len(pos)
        ert.deliver("/trackers", tracker_msg(t_ns, sent[0] if frame is None else frame, names,
                                             pos[k] if p is None else p, q[k] if qq is None else qq,
                                             ok if v is None else v, fid))
        sent[0] += 1

    t = T0_NS
    for _ in range(20):  # a good start
        t += dt
        send(t)
    good = sum(e.valid for e in ert.messages("body_estimate"))
    assert good >= 15
    p_nan = pos[0].copy()
    p_nan[3] = np.nan
    q_bad = q[0].copy()
    q_bad[4] *= 1.5
    cases = [
        ("nan_pose", dict(p=p_nan)),
        ("non_unit_quaternion", dict(qq=q_bad)),
        ("sensor_names", dict(names=["nose"] + list(SENSOR_NAMES[1:]))),
        ("sensor_count", dict(names=SENSOR_NAMES[:11])),
        ("empty_frame", dict(names=[], p=np.zeros((0, 3)), qq=np.zeros((0, 4)), v=np.zeros(0, bool))),
        ("frame_id", dict(fid="somewhere_else")),
        ("duplicate_names", dict(names=["back"] + list(SENSOR_NAMES[:11]))),
    ]
    for cause, kw in cases:
        for _ in range(3):
            t += dt
            send(t, **kw)
        assert ert.logger.count(cause) >= 3, cause
    t_last = t
    send(t_last - 5 * dt)  # backwards
    send(t_last - 5 * dt)  # repeated... and still backwards
    assert ert.logger.count("stamp_backwards") >= 1
    for _ in range(10):  # a burst at 10x the rate
        t += dt // 10
        send(t)
    assert ert.logger.count("burst") >= 1
    send(t + dt, frame=sent[0] + 50)  # 50 frames lost on the way
    assert ert.logger.count("dropped_frames") == 1 and node.dropped_frames >= 50
    send(t - 10 * NS_PER_S)  # a bag loop: reset instead of rejecting forever
    assert ert.logger.count("time_jump_back") == 1
    for _ in range(20):
        t += dt
        send(t - 10 * NS_PER_S)
    estimates = ert.messages("body_estimate")
    assert len(estimates) == sent[0]  # one estimate per frame, whatever came in
    assert estimates[-1].valid  # recovered after the loop
    assert all(e.invalid_reason for e in estimates if not e.valid)
    # every cause was logged once (then counted), no traceback-like internal error
    texts = [txt for _, txt in ert.log]
    for cause, _ in cases:
        assert sum(f"[{cause};" in x for x in texts) == 1, cause
    assert ert.logger.count("internal_error") == 0
    # invalid frames: no TF / teleop for them
    n_valid = sum(e.valid for e in estimates)
    assert len(ert.messages("/tf")) == n_valid == len(ert.messages("teleop/head"))
    assert_no_nan(ert)


def test_estimator_custom_frames_and_switches(stream):
    pos, q = stream
    ert = InMemoryRuntime("empose_estimator", {
        "publish_tf": False, "publish_teleop": True, "teleop_frame": "robot_base_link",
        "teleop_transform": "1 2 3 0 0 0.7071067811865476 0.7071067811865476", "world_frame": "world",
        "world_to_em_source": "0 0 1 0 0 0 1", "viz_rate": 0.0})
    EstimatorNode(ert, estimator=tiny_streaming_estimator())
    for k in range(12):
        ert.deliver("/trackers", tracker_msg(T0_NS + k * NS_PER_S // 120, k, SENSOR_NAMES, pos[k], q[k],
                                             np.ones(12, bool)))
    e = [x for x in ert.messages("body_estimate") if x.valid][-1]
    tf = ert.messages("/tf")[-1]
    assert [t.child_frame_id for t in tf.transforms] == ["empose_urdf/pelvis"]  # direct TF off
    static = ert.messages("/tf_static")[0].transforms
    assert [(s.header.frame_id, s.child_frame_id) for s in static] == [("em_source", "em_source_smpl"),
                                                                        ("world", "em_source")]
    head = ert.messages("teleop/head")[-1]
    assert head.header.frame_id == "robot_base_link"
    k = SMPL_BODY_JOINT_NAMES.index("head")
    j = np.array([e.joint_positions[k].x, e.joint_positions[k].y, e.joint_positions[k].z])
    rz90 = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    expect = rz90 @ SMPL_TO_REP103_ROTATION @ j + [1, 2, 3]
    assert np.allclose([head.pose.position.x, head.pose.position.y, head.pose.position.z], expect, atol=1e-6)


def test_optional_outputs_skipped_without_subscribers(stream):
    pos, q = stream
    ert = InMemoryRuntime("empose_estimator", {"viz_rate": 0.0}, external_subscribers=0)
    EstimatorNode(ert, estimator=tiny_streaming_estimator())
    for k in range(10):
        ert.deliver("/trackers", tracker_msg(T0_NS + k * NS_PER_S // 120, k, SENSOR_NAMES, pos[k], q[k],
                                             np.ones(12, bool)))
    n = sum(e.valid for e in ert.messages("body_estimate"))
    assert n >= 5 and len(ert.messages("/tf")) == n  # estimate and TF always
    assert ert.messages("joint_states") == ert.messages("teleop/head") == ert.messages("body_markers") == []
    assert len(ert.messages("robot_description")) >= 1  # latched: late subscribers must get it


def test_stale_frames_skipped_when_asked(stream):
    pos, q = stream
    clock = ManualClock(T0_NS)
    ert = InMemoryRuntime("empose_estimator", {"viz_rate": 0.0, "max_input_age_s": 0.05}, clock=clock)
    EstimatorNode(ert, estimator=tiny_streaming_estimator())
    for k in range(10):  # on time
        clock.set_ns(T0_NS + k * NS_PER_S // 120)
        ert.deliver("/trackers", tracker_msg(clock.now_ns(), k, SENSOR_NAMES, pos[k], q[k], np.ones(12, bool)))
    clock.set_ns(T0_NS + 10 * NS_PER_S // 120 + NS_PER_S // 10)  # 100 ms behind
    ert.deliver("/trackers", tracker_msg(T0_NS + 10 * NS_PER_S // 120, 10, SENSOR_NAMES, pos[10], q[10],
                                         np.ones(12, bool)))
    e = ert.messages("body_estimate")
    assert len(e) == 11 and e[9].valid and not e[10].valid and e[10].invalid_reason.startswith("stale_input")
    assert ert.logger.count("stale_input") == 1
    assert_no_nan(ert)


def test_estimator_needs_model():
    with pytest.raises(InputError, match="parameter 'model'"):
        EstimatorNode(InMemoryRuntime("empose_estimator", {}))
    with pytest.raises(EmposeError):
        EstimatorNode(InMemoryRuntime("empose_estimator", {"model": "/no/such/checkpoint"}))


def test_sensor_to_estimator_with_simulator():
    """The real simulator feeding the estimator end to end (short clip)."""
    clock = ManualClock(T0_NS)
    srt = InMemoryRuntime("empose_sensor", {"sim_actions": "jumping_jacks", "sim_clip_s": 4.0, "rate": 60.0,
                                            "sim_noise": "none", "sensors": "6", "viz_rate": 0.0}, clock=clock)
    ert = InMemoryRuntime("empose_estimator", {"viz_rate": 0.0}, clock=clock)
    EstimatorNode(ert, estimator=tiny_streaming_estimator())
    SensorNode(srt)
    wire(srt, ert)
    srt.advance(0.25 + 1e-6)
    tr = srt.messages("trackers")
    assert len(tr) == 15 and len(tr[0].names) == 6
    est = ert.messages("body_estimate")
    assert len(est) == 15 and sum(e.valid for e in est) >= 12
    assert_no_nan(ert)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))


def test_fallback_parameters_configure_the_denoiser():
    from empose_core.streaming.two_stage import TwoStageFallback
    from empose_ros.estimator_node import make_estimator

    se = make_estimator(P.resolve(P.EstimatorParams, {"model": "lgd_rnn_12", "fallback_model": "two_stage_12",
                                                      "fallback_fill_weight": 0.3}))
    assert isinstance(se.fallback, TwoStageFallback) and (se.fallback.mode, se.fallback.fill_weight) == ("fill", 0.3)
    se = make_estimator(P.resolve(P.EstimatorParams, {"model": "lgd_rnn_12", "fallback_model": "two_stage_12",
                                                      "fallback_mode": "replace"}))
    assert se.fallback.mode == "replace"
    assert make_estimator(P.resolve(P.EstimatorParams, {"model": "lgd_rnn_12"})).fallback is None
    with pytest.raises(InputError, match="fallback_mode"):
        P.resolve(P.EstimatorParams, {"fallback_mode": "swap"})
    with pytest.raises(InputError, match="fallback_fill_weight"):
        P.resolve(P.EstimatorParams, {"fallback_fill_weight": 1.5})
