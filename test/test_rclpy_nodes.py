"""The nodes on rclpy (ROS 2 Jazzy): parameter descriptors, topics, QoS, sim time, and a launch test.

Skipped where rclpy is not installed (this project's CI); written to pass on a sourced Jazzy workspace
with empose_msgs built (``colcon build --base-paths src/empose src/empose/msg_defs``, then
``source install/setup.bash``; ``colcon test --packages-select empose_ros``)."""
from __future__ import annotations

import os
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
pytest.importorskip("empose_msgs.msg")

from rclpy.parameter import Parameter  # noqa: E402

from empose_ros import params as P  # noqa: E402
from empose_ros import qos as Q  # noqa: E402
from empose_ros.rclpy_runtime import RclpyRuntime, make_node, to_rclpy_qos  # noqa: E402

pytestmark = pytest.mark.ros
os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")


@pytest.fixture()
def context():
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx, domain_id=int(os.environ.get("EMPOSE_TEST_DOMAIN", "77")))  # isolated graph
    yield ctx
    rclpy.try_shutdown(context=ctx)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    from empose_core.cli.main import main

    out = tmp_path_factory.mktemp("smoke") / "run"
    assert main(["train", "--config", "lgd_rnn_6_smoke", "--out", str(out)]) == 0
    return out


def spin_until(executor, cond, timeout=30.0):
    end = time.monotonic() + timeout
    while not cond() and time.monotonic() < end:
        executor.spin_once(timeout_sec=0.05)
    return cond()


def test_qos_mapping():
    from rclpy.qos import DurabilityPolicy, ReliabilityPolicy, qos_profile_sensor_data

    q = to_rclpy_qos(Q.SENSOR_DATA)
    assert q.reliability == qos_profile_sensor_data.reliability == ReliabilityPolicy.BEST_EFFORT
    assert q.depth == qos_profile_sensor_data.depth == 5
    assert to_rclpy_qos(Q.TF_STATIC).durability == DurabilityPolicy.TRANSIENT_LOCAL


def test_parameters_declared_with_descriptors(context):
    from rclpy.node import Node

    node = Node("empose_param_test", context=context,
                parameter_overrides=[Parameter("rate", value=60.0)])
    try:
        p = RclpyRuntime(node).parameters(P.SensorParams)
        assert p.rate == 60.0 and p.source == "simulator"
        d = node.describe_parameter("rate")
        assert "Publishing rate" in d.description and d.read_only
        assert d.floating_point_range[0].to_value == 1000.0
        assert node.describe_parameter("qos_depth").integer_range[0].from_value == 1
        assert "one of" in node.describe_parameter("source").additional_constraints
        assert node.has_parameter("use_sim_time")  # declared by rclpy itself
    finally:
        node.destroy_node()


def test_sensor_and_estimator_nodes(context, checkpoint):
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node

    from empose_msgs.msg import BodyEstimate, TrackerArray
    from sensor_msgs.msg import JointState
    from tf2_msgs.msg import TFMessage

    over = [Parameter("sim_actions", value="arms"),
            Parameter("sim_clip_s", value=4.0), Parameter("rate", value=60.0)]
    sensor = make_node("sensor", context=context, parameter_overrides=over)
    est = make_node("estimator", context=context,
                    parameter_overrides=[Parameter("model", value=str(checkpoint))])
    probe = Node("empose_probe", context=context)
    got = {"trackers": [], "estimates": [], "tf": [], "joints": []}
    probe.create_subscription(TrackerArray, "trackers", got["trackers"].append, 100)
    probe.create_subscription(BodyEstimate, "body_estimate", got["estimates"].append, 100)
    probe.create_subscription(TFMessage, "/tf", got["tf"].append, 100)
    probe.create_subscription(JointState, "joint_states", got["joints"].append, 100)
    ex = SingleThreadedExecutor(context=context)
    for n in (sensor, est, probe):
        ex.add_node(n)
    try:
        assert spin_until(ex, lambda: sum(e.valid for e in got["estimates"]) >= 10)
        e = [x for x in got["estimates"] if x.valid][-1]
        assert len(e.body_pose) == 63 and len(e.joint_names) == 22 and e.header.frame_id == "em_source_smpl"
        stamps = {(t.header.stamp.sec, t.header.stamp.nanosec) for t in got["trackers"]}
        assert (e.header.stamp.sec, e.header.stamp.nanosec) in stamps
        assert got["tf"] and len(got["tf"][-1].transforms) == 23
        assert got["joints"] and len(got["joints"][-1].position) == 63
        assert np.isfinite(np.array(got["joints"][-1].position)).all()
        names = est.get_node_names()
        assert "empose_sensor" in names and "empose_estimator" in names
    finally:
        ex.shutdown()
        for n in (sensor, est, probe):
            n.destroy_node()


def _load_launch(name):
    import importlib.util
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "launch" / name
    spec = importlib.util.spec_from_file_location(name.replace(".", "_"), path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.generate_launch_description()


def test_launch_files_describe_the_nodes():
    pytest.importorskip("launch_ros")
    from launch.actions import DeclareLaunchArgument
    from launch_ros.actions import Node

    for name, nodes in (("estimator.launch.py", {"estimator"}),
                        ("demo.launch.py", {"sensor", "estimator", "static_transform_publisher", "rviz2"})):
        ld = _load_launch(name)
        args = {e.name for e in ld.entities if isinstance(e, DeclareLaunchArgument)}
        assert "model" in args and "use_sim_time" in args
        execs = {e.node_executable for e in ld.entities if isinstance(e, Node)}
        assert nodes <= execs, (name, execs)


def test_ros2_launch_estimator(context, checkpoint):
    """``ros2 launch empose_ros estimator.launch.py`` brings the node up (seen in the graph) and stops on SIGINT."""
    import shutil
    import signal
    import subprocess

    if shutil.which("ros2") is None:
        pytest.skip("ros2 CLI not on PATH")
    try:
        from ament_index_python.packages import get_package_share_directory

        get_package_share_directory("empose_ros")
    except Exception:
        pytest.skip("empose_ros is not installed in the sourced workspace")
    from rclpy.node import Node

    env = dict(os.environ, ROS_DOMAIN_ID=os.environ.get("EMPOSE_TEST_DOMAIN", "77"))
    proc = subprocess.Popen(["ros2", "launch", "empose_ros", "estimator.launch.py", f"model:={checkpoint}"],
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    probe = Node("empose_launch_probe", context=context)
    try:
        end = time.monotonic() + 60
        while time.monotonic() < end and "empose_estimator" not in probe.get_node_names():
            time.sleep(0.2)
        assert "empose_estimator" in probe.get_node_names()
        end = time.monotonic() + 30
        while time.monotonic() < end and not any(t == "/body_estimate" for t, _ in probe.get_topic_names_and_types()):
            time.sleep(0.2)
        topics = dict(probe.get_topic_names_and_types())
        assert topics.get("/body_estimate") == ["empose_msgs/msg/BodyEstimate"]
        assert topics.get("/tf_static") == ["tf2_msgs/msg/TFMessage"]
    finally:
        probe.destroy_node()
        proc.send_signal(signal.SIGINT)
        out = proc.communicate(timeout=30)[0]
    assert proc.returncode == 0, out
