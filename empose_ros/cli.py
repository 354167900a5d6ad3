"""``empose node sensor|estimator``: run an empose ROS 2 node without ROS, over plain Cyclone DDS.

The nodes are the same classes ``ros2 run empose_ros sensor|estimator`` runs; here they speak
ROS 2-compatible DDS through :mod:`empose_ros.dds_runtime` (topics ``rt/...``, ROS type names and QoS,
visible to ``ros2 node list``), so a ROS-free sensor can feed a ROS estimator and the reverse.
Parameters: ``--params-file`` (a ROS 2 parameter YAML) first, then every ``--param name:=value``.
The node runs until SIGINT / SIGTERM (or ``--duration``) and exits 0 after a clean shutdown.

This module lives in ``empose_ros`` so the core never imports ROS code: ``empose_core.cli.main``
loads it as an optional plugin (``PLUGIN_MODULES``). It touches ``empose_ros`` (and through it rosbags and
cyclonedds): it is imported lazily inside :func:`run`, so ``empose`` works without them.
"""
from __future__ import annotations

import argparse
from typing import Any

_EPILOG = """examples:
  empose node sensor --param rate:=120 --param sim_actions:=walking
  empose node estimator --param model:=runs/lgd_rnn_12 --params-file config/estimator.yaml
  ROS_DOMAIN_ID=7 empose node sensor --param source:=file --param file_path:=data/0402_arms_M_clean.npz

environment: ROS_DOMAIN_ID (default 0), CYCLONEDDS_URI (a Cyclone configuration),
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (loopback only, as ROS 2 Jazzy)."""

NODES = ("sensor", "estimator")


def register(subparsers: Any) -> None:
    """Add the ``node`` subcommand to the ``empose`` parser."""
    p = subparsers.add_parser(
        "node", help="run the sensor or estimator ROS 2 node over Cyclone DDS (no ROS install needed)",
        description="Run an empose ROS 2 node on plain Cyclone DDS (ROS 2 Jazzy compatible).",
        epilog=_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("which", choices=NODES, help="which node")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME:=VALUE",
                   help="set a parameter (repeatable), e.g. rate:=120")
    p.add_argument("--params-file", action="append", default=[], metavar="YAML",
                   help="ROS 2 parameter file (<node>: ros__parameters: ...); repeatable, later files win")
    p.add_argument("--domain-id", type=int, default=None, metavar="N",
                   help="DDS domain (default: $ROS_DOMAIN_ID or 0)")
    p.add_argument("--name", default=None, help="node name (default empose_sensor / empose_estimator)")
    p.add_argument("--namespace", default="", help="node namespace (default: none)")
    p.add_argument("--duration", type=float, default=None, metavar="S",
                   help="stop after S seconds (default: run until SIGINT/SIGTERM)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    # Lazy: `empose --help` must not need cyclonedds or rosbags.
    from empose_ros.dds_runtime import DdsRuntime
    from empose_ros.params import (ESTIMATOR_NODE_NAME, SENSOR_NODE_NAME, load_params_file,
                                   parse_assignments)

    name = args.name or (SENSOR_NODE_NAME if args.which == "sensor" else ESTIMATOR_NODE_NAME)
    values: dict[str, Any] = {}
    for path in args.params_file:
        values.update(load_params_file(path, name, args.namespace))
    values.update(parse_assignments(args.param))
    runtime = DdsRuntime(name, values, namespace=args.namespace, domain_id=args.domain_id)
    node = None
    try:
        runtime.install_signal_handlers()
        if args.which == "sensor":
            from empose_ros.sensor_node import SensorNode

            node = SensorNode(runtime)
        else:
            from empose_ros.estimator_node import EstimatorNode

            node = EstimatorNode(runtime)
        runtime.spin(args.duration)
    finally:
        runtime.close()  # stops the executor first, so no callback runs while the node closes
        if node is not None:
            node.close()
    return 0
