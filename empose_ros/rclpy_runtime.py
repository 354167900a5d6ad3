"""The rclpy adapter: the empose nodes as ``rclpy.node.Node`` subclasses (ROS 2 Jazzy).

:class:`RclpyRuntime` implements :class:`~empose_ros.runtime.Runtime` on an rclpy node:

* **parameters**: every field of the node's parameter dataclass is declared with
  ``declare_parameter(name, default, ParameterDescriptor(description=..., additional_constraints=...,
  read_only=True, floating_point_range=[...] / integer_range=[...]))`` (:mod:`empose_ros.params` is the
  single source); values are read once at start (hence ``read_only``) and validated like everywhere else;
* **messages** cross as CDR bytes: publishers get ``publish(bytes)`` (rclpy's ``publish_raw``) of
  rosbags' serialization, subscriptions are created with ``raw=True`` and decoded by rosbags, so the node
  logic needs no rclpy message classes (the types must still be built and sourced, ``empose_msgs``
  included, because rclpy needs their type support);
* **QoS**: :class:`~empose_ros.qos.QosSpec` -> ``rclpy.qos.QoSProfile``; incompatible-QoS events are logged;
* **time**: ``node.get_clock()`` (ROS time; ``use_sim_time``, which rclpy declares on every node itself,
  switches it to ``/clock``); timers are ``node.create_timer``;
* **logging**: ``node.get_logger()`` with the once-per-cause throttling of :class:`~empose_ros.runtime.NodeLogger`.

Entry points (``setup.py`` console scripts, ``ros2 run empose_ros sensor|estimator``): :func:`sensor_main`,
:func:`estimator_main`. Everything here imports rclpy lazily, so the module can be imported without ROS.
"""
from __future__ import annotations

import importlib
import sys
from typing import Any, Callable, TypeVar

from empose_core.errors import EmposeError, InputError
from empose_ros import qos as Q
from empose_ros.params import ESTIMATOR_NODE_NAME, SENSOR_NODE_NAME, param_specs, resolve
from empose_ros.runtime import Clock, NodeLogger, Publisher, Runtime, Subscription, Timer, messages

T = TypeVar("T")


def ros_message_type(typename: str) -> Any:
    """The rclpy message class of ``pkg/msg/Name`` (``from pkg.msg import Name``).

    Raises:
        InputError: the package is not built / sourced.
    """
    pkg, _, name = typename.split("/")
    try:
        return getattr(importlib.import_module(f"{pkg}.msg"), name)
    except (ImportError, AttributeError) as exc:
        raise InputError(f"ROS message type {typename}: not found ({exc}); build and source the workspace "
                         f"that contains '{pkg}' (colcon build, then source install/setup.bash)") from None


def to_rclpy_qos(spec: Q.QosSpec) -> Any:
    """``rclpy.qos.QoSProfile`` of a :class:`~empose_ros.qos.QosSpec`."""
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if spec.history == Q.KEEP_ALL else HistoryPolicy.KEEP_LAST,
        depth=spec.depth,
        reliability=ReliabilityPolicy.RELIABLE if spec.reliability == Q.RELIABLE else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if spec.durability == Q.TRANSIENT_LOCAL
        else DurabilityPolicy.VOLATILE)


def parameter_descriptor(spec: Any) -> Any:
    """The ``rcl_interfaces.msg.ParameterDescriptor`` of a :class:`~empose_ros.params.ParamSpec`."""
    from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor

    kw: dict[str, Any] = {"description": spec.description, "additional_constraints": spec.constraints,
                          "read_only": True}
    if spec.type is float and spec.min is not None and spec.max is not None:
        kw["floating_point_range"] = [FloatingPointRange(from_value=float(spec.min), to_value=float(spec.max),
                                                         step=0.0)]
    elif spec.type is int and spec.min is not None and spec.max is not None:
        kw["integer_range"] = [IntegerRange(from_value=int(spec.min), to_value=int(spec.max), step=1)]
    return ParameterDescriptor(**kw)


def _event_callbacks(kind: str, logger: NodeLogger, topic: str) -> Any:
    try:
        from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    except ImportError:  # rclpy before Iron
        from rclpy.qos_event import PublisherEventCallbacks, SubscriptionEventCallbacks

    def incompatible(event: Any) -> None:
        logger.once(f"incompatible_qos:{topic}", f"{topic}: a {'subscription' if kind == 'pub' else 'publisher'} "
                    f"with incompatible QoS (policy {event.last_policy_kind}); no data flows between them")

    if kind == "pub":
        return PublisherEventCallbacks(incompatible_qos=incompatible)
    return SubscriptionEventCallbacks(incompatible_qos=incompatible)


class _RclpyClock(Clock):
    def __init__(self, node: Any) -> None:
        self._node = node

    @property
    def use_sim_time(self) -> bool:  # type: ignore[override]
        return bool(self._node.get_parameter("use_sim_time").value)

    def now_ns(self) -> int:
        return int(self._node.get_clock().now().nanoseconds)


class _RclpyPublisher(Publisher):
    def __init__(self, pub: Any, typename: str, qos: Q.QosSpec) -> None:
        self._pub = pub
        self.topic = pub.topic_name
        self.typename = typename
        self.qos = qos
        self._msgs = messages()

    def publish(self, msg: Any) -> None:
        self._pub.publish(self._msgs.serialize(msg, self.typename))

    def subscription_count(self) -> int:
        return int(self._pub.get_subscription_count())


class _RclpySubscription(Subscription):
    def __init__(self, sub: Any, typename: str, qos: Q.QosSpec) -> None:
        self._sub = sub
        self.topic = sub.topic_name
        self.typename = typename
        self.qos = qos


class _RclpyTimer(Timer):
    def __init__(self, timer: Any, period_s: float) -> None:
        self._timer = timer
        self.period_s = period_s

    def cancel(self) -> None:
        self._timer.cancel()


class RclpyRuntime(Runtime):
    """:class:`~empose_ros.runtime.Runtime` on an ``rclpy.node.Node`` (module docstring)."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.node_name = node.get_name()
        self.namespace = node.get_namespace()
        log = node.get_logger()
        emit = {"debug": log.debug, "info": log.info, "warning": log.warning, "error": log.error}
        self.logger = NodeLogger(lambda level, text: emit[level](text))
        self.clock = _RclpyClock(node)
        self._msgs = messages()

    def parameters(self, cls: type[T]) -> T:
        values = {}
        for spec in param_specs(cls):
            if not self.node.has_parameter(spec.name):
                self.node.declare_parameter(spec.name, spec.default, parameter_descriptor(spec))
            values[spec.name] = self.node.get_parameter(spec.name).value
        return resolve(cls, values, f"ROS parameters of {self.node.get_fully_qualified_name()}")

    def create_publisher(self, topic: str, typename: str, qos: Q.QosSpec) -> Publisher:
        pub = self.node.create_publisher(ros_message_type(typename), topic, to_rclpy_qos(qos),
                                         event_callbacks=_event_callbacks("pub", self.logger, topic))
        return _RclpyPublisher(pub, typename, qos)

    def create_subscription(self, topic: str, typename: str, callback: Callable[[Any], None],
                            qos: Q.QosSpec) -> Subscription:
        decode = self._msgs.deserialize
        log = self.logger

        def on_data(data: bytes) -> None:
            try:
                msg = decode(data, typename)
            except InputError as exc:
                log.once(f"bad_cdr:{topic}", f"undecodable message on {topic}: {exc}")
                return
            callback(msg)

        sub = self.node.create_subscription(ros_message_type(typename), topic, on_data, to_rclpy_qos(qos),
                                            event_callbacks=_event_callbacks("sub", self.logger, topic), raw=True)
        return _RclpySubscription(sub, typename, qos)

    def create_timer(self, period_s: float, callback: Callable[[], None]) -> Timer:
        return _RclpyTimer(self.node.create_timer(float(period_s), callback), float(period_s))


def _node_class() -> type:
    from rclpy.node import Node

    class EmposeNode(Node):
        """An rclpy node hosting one empose node-logic class (SensorNode or EstimatorNode)."""

        def __init__(self, node_name: str, logic: Callable[[Runtime], Any], **kwargs: Any) -> None:
            super().__init__(node_name, **kwargs)
            self.runtime = RclpyRuntime(self)
            self.logic = logic(self.runtime)

        def destroy_node(self) -> None:
            close = getattr(self.logic, "close", None)
            if close is not None:
                close()
            super().destroy_node()

    return EmposeNode


def make_node(which: str, **node_kwargs: Any) -> Any:
    """An rclpy node running the ``'sensor'`` or ``'estimator'`` logic (rclpy must be initialised).

    Raises:
        EmposeError: bad parameters or model files (from the node logic).
    """
    if which == "sensor":
        from empose_ros.sensor_node import SensorNode

        return _node_class()(SENSOR_NODE_NAME, SensorNode, **node_kwargs)
    if which == "estimator":
        from empose_ros.estimator_node import EstimatorNode

        return _node_class()(ESTIMATOR_NODE_NAME, EstimatorNode, **node_kwargs)
    raise InputError(f"node {which!r}: expected 'sensor' or 'estimator'")


def _main(which: str, args: list[str] | None) -> int:
    import rclpy

    try:
        from rclpy.executors import ExternalShutdownException
    except ImportError:  # pragma: no cover - very old rclpy
        ExternalShutdownException = KeyboardInterrupt  # type: ignore[misc,assignment]

    rclpy.init(args=args if args is not None else sys.argv)
    node = None
    try:
        node = make_node(which)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except EmposeError as exc:
        print(f"empose_ros {which}: error: {exc}", file=sys.stderr)
        return 2
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


def sensor_main(args: list[str] | None = None) -> int:
    """``ros2 run empose_ros sensor``."""
    return _main("sensor", args)


def estimator_main(args: list[str] | None = None) -> int:
    """``ros2 run empose_ros estimator``."""
    return _main("estimator", args)
