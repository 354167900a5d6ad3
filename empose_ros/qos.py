"""QoS profiles of the empose nodes, independent of the middleware (rclpy or Cyclone DDS).

A :class:`QosSpec` is a plain frozen value; the adapters map it to an ``rclpy.qos.QoSProfile``
(:mod:`empose_ros.rclpy_runtime`) or a ``cyclonedds.qos.Qos`` (:mod:`empose_ros.dds_runtime`).

Profiles (ros-conventions.md §4.1, §B3.1; rclpy / rmw / tf2_ros values on Jazzy):

==========================  ==========  ===========  ===============  ====================================
profile                     history     reliability  durability       used for
==========================  ==========  ===========  ===============  ====================================
:data:`DEFAULT`             KEEP_LAST   RELIABLE     VOLATILE         every output (depth 10, rclpy's
                            10                                        ``create_publisher(..., 10)``)
:data:`SENSOR_DATA`         KEEP_LAST 5 BEST_EFFORT  VOLATILE         the estimator's ``trackers``
                                                                      subscription (``qos_profile_sensor_data``)
:data:`TF`                  KEEP_LAST   RELIABLE     VOLATILE         ``/tf`` (tf2 broadcaster and listener)
                            100
:data:`TF_STATIC`           KEEP_LAST 1 RELIABLE     TRANSIENT_LOCAL  ``/tf_static`` broadcaster (one message
                                                                      holding every static transform)
:data:`TF_STATIC_LISTENER`  KEEP_LAST   RELIABLE     TRANSIENT_LOCAL  a ``/tf_static`` reader (tf2 listener)
                            100
:data:`LATCHED`             KEEP_LAST 1 RELIABLE     TRANSIENT_LOCAL  ``robot_description`` (URDF), as
                                                                      robot_state_publisher publishes it
==========================  ==========  ===========  ===============  ====================================

Rule (MOCAP4ROS2, ros-conventions §1.1): publish RELIABLE (it matches reliable and best-effort
readers), subscribe with the sensor-data profile. A best-effort writer does not match a reliable
reader, and a volatile writer does not match a transient-local reader.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

from empose_core.errors import InputError

KEEP_LAST = "keep_last"
KEEP_ALL = "keep_all"
RELIABLE = "reliable"
BEST_EFFORT = "best_effort"
VOLATILE = "volatile"
TRANSIENT_LOCAL = "transient_local"

HISTORIES = (KEEP_LAST, KEEP_ALL)
RELIABILITIES = (RELIABLE, BEST_EFFORT)
DURABILITIES = (VOLATILE, TRANSIENT_LOCAL)
MAX_DEPTH = 100_000


@dataclass(frozen=True)
class QosSpec:
    """Middleware-independent QoS of one publisher or subscription.

    Attributes:
        history: ``'keep_last'`` or ``'keep_all'``.
        depth: queue depth for keep_last (>= 1; ignored for keep_all).
        reliability: ``'reliable'`` or ``'best_effort'``.
        durability: ``'volatile'`` or ``'transient_local'`` (late joiners get the last ``depth`` samples).

    Raises:
        InputError: an unknown policy name or a depth outside [1, 100000].
    """

    history: str = KEEP_LAST
    depth: int = 10
    reliability: str = RELIABLE
    durability: str = VOLATILE

    def __post_init__(self) -> None:
        if self.history not in HISTORIES:
            raise InputError(f"QoS history {self.history!r}: expected one of {list(HISTORIES)}")
        if self.reliability not in RELIABILITIES:
            raise InputError(f"QoS reliability {self.reliability!r}: expected one of {list(RELIABILITIES)}")
        if self.durability not in DURABILITIES:
            raise InputError(f"QoS durability {self.durability!r}: expected one of {list(DURABILITIES)}")
        if isinstance(self.depth, bool) or not isinstance(self.depth, int) or not 1 <= self.depth <= MAX_DEPTH:
            raise InputError(f"QoS depth {self.depth!r}: expected an integer in [1, {MAX_DEPTH}]")

    def with_overrides(self, depth: int | None = None, reliability: str | None = None,
                       history: str | None = None, durability: str | None = None) -> "QosSpec":
        """A copy with the given policies changed (None = keep); validated like the constructor."""
        return replace(self, depth=self.depth if depth is None else depth,
                       reliability=self.reliability if reliability is None else reliability,
                       history=self.history if history is None else history,
                       durability=self.durability if durability is None else durability)

    def describe(self) -> str:
        """Short text, e.g. ``'reliable/volatile/keep_last 10'`` (for logs and docs)."""
        h = KEEP_ALL if self.history == KEEP_ALL else f"{KEEP_LAST} {self.depth}"
        return f"{self.reliability}/{self.durability}/{h}"


#: rclpy's default for ``create_publisher(Msg, topic, 10)``.
DEFAULT = QosSpec()
#: ``rclpy.qos.qos_profile_sensor_data``.
SENSOR_DATA = QosSpec(depth=5, reliability=BEST_EFFORT)
#: ``/tf`` as tf2_ros' TransformBroadcaster / TransformListener use it.
TF = QosSpec(depth=100)
#: ``/tf_static`` as tf2_ros' StaticTransformBroadcaster publishes it.
TF_STATIC = QosSpec(depth=1, durability=TRANSIENT_LOCAL)
#: ``/tf_static`` as tf2_ros' listener subscribes.
TF_STATIC_LISTENER = QosSpec(depth=100, durability=TRANSIENT_LOCAL)
#: Latched one-sample topics (``robot_description``).
LATCHED = QosSpec(depth=1, durability=TRANSIENT_LOCAL)


def publisher_qos(depth: int = 10, reliability: str = RELIABLE) -> QosSpec:
    """A volatile keep-last output profile with the given depth and reliability (node parameters)."""
    return QosSpec(depth=depth, reliability=reliability)


def subscription_qos(depth: int = 5, reliability: str = BEST_EFFORT) -> QosSpec:
    """A volatile keep-last input profile (default = the sensor-data profile)."""
    return QosSpec(depth=depth, reliability=reliability)


def compatible(writer: QosSpec, reader: QosSpec) -> bool:
    """Whether a writer with ``writer`` QoS matches a reader with ``reader`` QoS (DDS request/offer
    rules for reliability and durability)."""
    if reader.reliability == RELIABLE and writer.reliability == BEST_EFFORT:
        return False
    if reader.durability == TRANSIENT_LOCAL and writer.durability == VOLATILE:
        return False
    return True
