"""The ``empose`` commands of ``empose_ros``: ``node``, ``record``, ``bag``, ``bag-eval`` and ``demo``.

``empose node sensor|estimator``: run an empose ROS 2 node without ROS, over plain Cyclone DDS.

The nodes are the same classes ``ros2 run empose_ros sensor|estimator`` runs; here they speak
ROS 2-compatible DDS through :mod:`empose_ros.dds_runtime` (topics ``rt/...``, ROS type names and QoS,
visible to ``ros2 node list``), so a ROS-free sensor can feed a ROS estimator and the reverse.
Parameters: ``--params-file`` (a ROS 2 parameter YAML) first, then every ``--param name:=value``.
The node runs until SIGINT / SIGTERM (or ``--duration``) and exits 0 after a clean shutdown.

``empose record`` (DDS -> rosbag2 MCAP bag), ``empose bag info|recover|simulate``, ``empose bag-eval``
(the estimator over a bag, offline) and ``empose demo``: :mod:`empose_ros.bag`, :mod:`empose_ros.demo`,
``docs/bags.md``.

This module lives in ``empose_ros`` so the core never imports ROS code: ``empose_core.cli.main``
loads it as an optional plugin (``PLUGIN_MODULES``). It touches ``empose_ros`` (and through it rosbags and
cyclonedds) only inside the command functions, so ``empose --help`` works without them.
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
#: What the bag commands need (the ``ros`` extra of setup.py); cyclonedds only for DDS (record, demo --live).
BAG_MODULES = ("rosbags", "mcap", "mcap_ros2")


def require(command: str, modules: tuple[str, ...] = BAG_MODULES) -> None:
    """A one-line error instead of an ImportError traceback when an optional dependency is missing."""
    import importlib.util

    from empose_core.errors import InputError

    missing = [m for m in modules if importlib.util.find_spec(m) is None]
    if missing:
        names = {"mcap_ros2": "mcap-ros2-support"}
        raise InputError(f"{command} needs {', '.join(names.get(m, m) for m in missing)}: "
                         "pip install -e '.[ros]' (or pip install rosbags mcap mcap-ros2-support cyclonedds)")


def register(subparsers: Any) -> None:
    """Add ``node``, ``record``, ``bag``, ``bag-eval`` and ``demo`` to the ``empose`` parser."""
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
    from empose_ros import demo

    _register_record(subparsers)
    _register_bag(subparsers)
    _register_bag_eval(subparsers)
    demo.register(subparsers)


def run(args: argparse.Namespace) -> int:
    # Lazy: `empose --help` must not need cyclonedds or rosbags.
    require("empose node", ("rosbags", "cyclonedds"))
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


# ----------------------------------------------------------------------------------------------------------
# empose record

_RECORD_EPILOG = """examples:
  empose record --out bags/run1                               # every empose topic, until Ctrl-C
  empose record --out bags/trackers --topics /trackers --duration 60
  empose record --out bags/x --topics /trackers,/tf_static --topics /chatter:std_msgs/msg/String
  ROS_DOMAIN_ID=7 empose record --out bags/run2 --compression none

default topics: the sensor and estimator node outputs (/trackers, /trackers/poses, /body_estimate, /tf,
/tf_static, /joint_states, /robot_description, /teleop/*, /body_markers, /diagnostics).
Subscriptions are reliable keep-all (latched topics transient local): a reliable publisher loses nothing
to the recorder. SIGINT / SIGTERM / --duration close the bag; after SIGKILL run 'empose bag recover BAG'.
environment: ROS_DOMAIN_ID, CYCLONEDDS_URI, ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (as empose node)."""


def _register_record(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "record", help="record ROS 2 topics into a rosbag2 MCAP bag over Cyclone DDS (no ROS install needed)",
        description="Record topics over the ROS-free DDS runtime into a rosbag2 bag (MCAP storage, metadata "
                    "version 9, message definitions, type hashes, offered QoS), as 'ros2 bag record -s mcap'.",
        epilog=_RECORD_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", "-o", required=True, metavar="BAG", help="bag directory to create")
    p.add_argument("--topics", action="append", default=[], metavar="T[,T...]",
                   help="topics: empose topic names, or NAME:pkg/msg/Type for others (repeatable; default: all "
                        "empose topics)")
    p.add_argument("--duration", type=float, default=None, metavar="S", help="stop after S seconds")
    p.add_argument("--domain-id", type=int, default=None, metavar="N", help="DDS domain (default $ROS_DOMAIN_ID or 0)")
    p.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd",
                   help="MCAP chunk compression (default zstd)")
    p.add_argument("--chunk-size", type=int, default=1 << 20, metavar="BYTES", help="chunk size (default 1 MiB)")
    p.add_argument("--chunk-interval", type=float, default=1.0, metavar="S",
                   help="close a chunk at the latest S seconds after its first message: bounds what a SIGKILL "
                        "loses (default 1)")
    p.add_argument("--fsync", action="store_true", help="fsync every closed chunk (survives power loss)")
    p.add_argument("--force", action="store_true", help="replace an existing bag directory")
    p.add_argument("--quiet", action="store_true", help="no live status line")
    p.set_defaults(func=run_record)


def run_record(args: argparse.Namespace) -> int:
    import sys

    require("empose record", BAG_MODULES + ("cyclonedds",))
    from empose_core.errors import InputError
    from empose_ros.bag.record import Recorder, parse_topics, status_line

    if args.duration is not None and not args.duration > 0:
        raise InputError(f"--duration {args.duration}: expected a positive number of seconds")
    if not args.chunk_interval > 0:
        raise InputError(f"--chunk-interval {args.chunk_interval}: expected a positive number of seconds")
    specs = parse_topics(args.topics)
    rec = Recorder(args.out, specs, domain_id=args.domain_id, compression=args.compression,
                   chunk_size=args.chunk_size, chunk_interval_s=args.chunk_interval, fsync=args.fsync,
                   force=args.force)
    rec.install_signal_handlers()
    live = not args.quiet and sys.stderr.isatty()
    print(f"empose record: {len(specs)} topic(s) -> {args.out} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    report = rec.run(args.duration, status=status_line if live else None)
    if live:
        print(file=sys.stderr)
    for line in report.lines():
        print(line)
    return 0


# ----------------------------------------------------------------------------------------------------------
# empose bag info | recover | simulate

_BAG_EPILOG = """examples:
  empose bag info bags/demo_9001
  empose bag recover bags/run1                # after the recorder was killed (SIGKILL, power loss)
  empose bag simulate --out bags/my_subject --actions walking,arms --noise realistic_dropouts --seed 3"""


def _register_bag(subparsers: Any) -> None:
    p = subparsers.add_parser("bag", help="inspect, repair or synthesise rosbag2 bags (info, recover, simulate)",
                              description="Tools for rosbag2 bags without ROS.", epilog=_BAG_EPILOG,
                              formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(title="bag commands", metavar="CMD", dest="bag_cmd")
    i = sub.add_parser("info", help="topics, types, counts, duration, QoS of a bag (MCAP or sqlite3)")
    i.add_argument("bag", metavar="BAG", help="bag directory, .mcap or .db3 file")
    i.add_argument("--json", action="store_true", help="print one JSON object")
    i.set_defaults(func=run_bag_info)
    r = sub.add_parser("recover", help="make a complete bag of an MCAP bag whose recorder was killed",
                       description="Read the MCAP file sequentially up to the first incomplete chunk and write "
                                   "everything before it as a complete bag (summary, metadata.yaml). In place by "
                                   "default, keeping the damaged file as <name>.mcap.damaged.")
    r.add_argument("bag", metavar="BAG", help="bag directory or .mcap file")
    r.add_argument("--out", metavar="DIR", default=None, help="write the recovered bag here instead of in place")
    r.add_argument("--no-backup", action="store_true", help="in place: delete the damaged file")
    r.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd")
    r.set_defaults(func=run_bag_recover)
    s = sub.add_parser("simulate", help="a synthetic bag with ground truth (12 sensors, several actions)",
                       description="Simulate a subject (procedural motion, virtual EM sensors, noise) and write a "
                                   "bag with /trackers, /ground_truth/body and /ground_truth/action, plus the "
                                   "subject's offsets file (docs/bags.md).")
    s.add_argument("--out", required=True, metavar="BAG", help="bag directory to create")
    s.add_argument("--subject", type=int, default=0, metavar="I", help="synthetic subject index (9001 + I; default 0)")
    s.add_argument("--seed", type=int, default=0, help="data-set seed (default 0)")
    s.add_argument("--actions", default="walking,arms,lunges,jumping_jacks", metavar="A,B,...",
                   help="one take per action (default walking,arms,lunges,jumping_jacks)")
    s.add_argument("--seconds", type=float, default=10.0, metavar="S", help="seconds per take (default 10)")
    s.add_argument("--noise", default="default", help="noise profile: none, paper, default, realistic_dropouts, harsh")
    s.add_argument("--fps", type=float, default=60.0, help="frame rate (default 60 Hz, the model's training rate)")
    s.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd")
    s.add_argument("--force", action="store_true", help="replace an existing bag directory")
    s.set_defaults(func=run_bag_simulate)
    p.set_defaults(func=lambda a: (p.print_help(), 0)[1])


def run_bag_info(args: argparse.Namespace) -> int:
    import json

    require("empose bag info")
    from empose_ros.bag.reader import bag_info

    info = bag_info(args.bag)
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    print(f"bag: {info['path']} ({info['storage']}, {info['messages']} messages, {info['duration_s']:.3f} s)")
    for name, t in info["topics"].items():
        qos = "; ".join(t["qos"]) or "no offered QoS"
        print(f"  {name}: {t['type']}, {t['messages']} messages ({qos})")
    if info["custom_data"]:
        print("custom_data: " + ", ".join(f"{k}={v}" for k, v in info["custom_data"].items()))
    return 0


def run_bag_recover(args: argparse.Namespace) -> int:
    require("empose bag recover", ("mcap", "rosbags"))
    from empose_ros.bag.recover import recover_bag

    rep = recover_bag(args.bag, out=args.out, compression=args.compression, backup=not args.no_backup)
    state = "the file was complete; rewritten" if rep.complete else f"reading stopped at the damage ({rep.stopped_at})"
    print(f"recovered {rep.messages} messages on {len(rep.topics)} topic(s) into {rep.output}: {state}")
    for name, n in sorted(rep.topics.items()):
        print(f"  {name}: {n}")
    if rep.backup is not None:
        print(f"damaged file kept as {rep.backup}")
    for w in rep.warnings:
        print(f"empose: warning: {w}")
    return 0


def run_bag_simulate(args: argparse.Namespace) -> int:
    require("empose bag simulate")
    from empose_ros.bag.sample import simulate_bag

    actions = [a.strip() for a in args.actions.split(",") if a.strip()]
    r = simulate_bag(args.out, subject_index=args.subject, seed=args.seed, actions=actions,
                     seconds_per_action=args.seconds, noise=args.noise, fps=args.fps, compression=args.compression,
                     force=args.force)
    print(f"wrote {r.path}: subject {r.subject}, {r.frames} frames ({r.seconds:.1f} s at {r.fps:g} Hz), actions "
          f"{', '.join(r.actions)}, noise {r.noise}, {r.bytes / 1e6:.2f} MB; offsets {r.offsets.name}")
    return 0


# ----------------------------------------------------------------------------------------------------------
# empose bag-eval

_BAG_EVAL_EPILOG = """examples:
  empose bag-eval bags/demo_9001                                  # metrics, latency, speed
  empose bag-eval bags/demo_9001 --out /tmp/demo_out --plots /tmp/plots
  empose bag-eval recording.db3 --model runs/lgd_rnn_12 --calibration data/0402_offsets.npz --json
  empose bag-eval run1 --param bad_reading:=frame --param tf_prefix:=body/

Reads TrackerArray messages (and the ground truth /ground_truth/body, if present) from an MCAP or sqlite3
bag, runs the streaming estimator offline exactly as the estimator node would (deterministic), prints the
metrics on the all / avail / miss splits (same JSON keys as 'empose eval'), latency per frame, dropped and
invalid frames, and the speed; --out writes every output topic of the estimator node, stamped as the input.
calibration: --calibration FILE, else the subject's <subject>_offsets.npz beside the bag (custom_data
empose.subject), else none ('--calibration none' forces none)."""


def _register_bag_eval(subparsers: Any) -> None:
    p = subparsers.add_parser(
        "bag-eval", help="run the estimator over a bag offline: metrics, latency, output bag",
        description="Evaluate the streaming estimator on a recorded bag (offline, deterministic).",
        epilog=_BAG_EVAL_EPILOG, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("bag", metavar="IN_BAG", help="bag directory, .mcap or .db3 file")
    p.add_argument("--out", metavar="OUT_BAG", default=None, help="write the estimator's output topics to this new bag")
    p.add_argument("--model", default=None, metavar="NAME|CKPT", help="model (default lgd_rnn_12, shipped)")
    p.add_argument("--calibration", default=None, metavar="FILE|none", help="subject offsets (see below)")
    p.add_argument("--topic", default=None, help="TrackerArray topic (default: the only one, or /trackers)")
    p.add_argument("--gt-topic", default=None, help="ground-truth BodyEstimate topic (default /ground_truth/body)")
    p.add_argument("--split", choices=("all", "avail", "miss"), default="all", help="split of the headline numbers")
    p.add_argument("--param", "-p", action="append", default=[], metavar="NAME:=VALUE",
                   help="an estimator-node parameter (repeatable), e.g. bad_reading:=frame")
    p.add_argument("--params-file", action="append", default=[], metavar="YAML",
                   help="ROS 2 parameter file for empose_estimator (repeatable)")
    p.add_argument("--threads", type=int, default=None, metavar="N",
                   help="torch threads (default: --param threads:=N, else the CPUs, at most 4)")
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (no table, no bar)")
    p.add_argument("--plots", metavar="DIR", default=None, help="write PNG plots (per action, over time, per joint)")
    p.add_argument("--compression", choices=("none", "lz4", "zstd"), default="zstd", help="output bag compression")
    p.add_argument("--force", action="store_true", help="replace an existing output bag")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run_bag_eval)


def estimator_values(params: list[str], files: list[str]) -> dict[str, Any]:
    """``--params-file`` then ``--param`` values for the estimator node."""
    from empose_ros.params import ESTIMATOR_NODE_NAME, load_params_file, parse_assignments

    values: dict[str, Any] = {}
    for f in files:
        values.update(load_params_file(f, ESTIMATOR_NODE_NAME))
    values.update(parse_assignments(params))
    return values


def progress_bars(enabled: bool) -> tuple[Any, Any]:
    """(``progress(stage, done, total)`` for :func:`~empose_ros.bag.evaluate.bag_eval`, ``close()``)."""
    import sys

    bars: dict[str, Any] = {}

    def progress(stage: str, done: int, total: int) -> None:
        if not enabled:
            return
        from tqdm import tqdm

        if stage not in bars:
            for b in bars.values():
                b.close()
            bars[stage] = tqdm(total=total, desc=f"bag-eval {stage}", unit="msg" if stage != "estimate" else "frame",
                               file=sys.stderr, leave=False)
        b = bars[stage]
        b.update(max(0, done - b.n))

    def close() -> None:
        for b in bars.values():
            b.close()
        bars.clear()

    return progress, close


def run_bag_eval(args: argparse.Namespace) -> int:
    import json
    import sys

    require("empose bag-eval")
    from empose_ros.bag.evaluate import bag_eval, format_report

    values = estimator_values(args.param, args.params_file)
    progress, close = progress_bars(not args.json and not args.quiet)
    try:
        res = bag_eval(args.bag, args.out, model=args.model, params=values, calibration=args.calibration,
                       threads=args.threads, split=args.split, tracker_topic=args.topic, gt_topic=args.gt_topic,
                       compression=args.compression, force=args.force, progress=progress)
    finally:
        close()
    plots = []
    if args.plots is not None and res.evaluation is not None:
        from empose_core.evaluate.plots import write_evaluation_plots

        plots = write_evaluation_plots({res.label: res.evaluation}, args.plots, split=args.split)
    if args.json:
        d = res.to_dict()
        d["plots"] = [str(p) for p in plots]
        print(json.dumps(d, indent=2, allow_nan=False))
        return 0
    for w in res.warnings:
        print(f"empose: warning: {w}", file=sys.stderr)
    print(format_report(res))
    for p in plots:
        print(f"plot: {p}")
    return 0
