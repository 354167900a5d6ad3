"""Node parameters, declared once: the single source for ROS ParameterDescriptors, the DDS runtime's
``--param name:=value`` / ``--params-file`` parsing, and the parameter tables in ``docs/ros.md``.

Each node has a frozen dataclass (:class:`SensorParams`, :class:`EstimatorParams`) whose fields carry
their default, type (bool, int, float or str), description, and optional range / choices in the
field metadata (:func:`param`). Everything that reads parameters goes through :func:`resolve`, which
coerces and validates values and rejects unknown names (a YAML key that does nothing is a bug, see
ros-conventions.md §6).

Only scalar parameter types are used: an empty list default cannot carry a type in rclpy (it is
inferred as a byte array), so lists are comma-separated strings (``sensors: "back,head,..."``) and
poses are ``"x y z qx qy qz qw"`` strings (metres, quaternion (x, y, z, w)).

``use_sim_time`` is not a node field: rclpy declares it on every node itself; the DDS runtime reads
it as :data:`USE_SIM_TIME` (see :func:`split_runtime_params`).

Frames (defaults; every name is a parameter):

* ``em_source`` - the EM source (transmitter) frame in REP-103 axes (x forward, y left, z up);
* ``em_source_smpl`` - same origin, SMPL axes (x = left, y = up, z = forward of a subject at heading 0):
  the frame the TrackerArray poses and the body estimate are expressed in. The estimator publishes the
  fixed rotation ``em_source -> em_source_smpl`` on ``/tf_static``
  (:data:`empose_ros.estimator_node.SMPL_TO_REP103_QUATERNION`).
"""
from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence, TypeVar

from empose_core.errors import DataFileError, InputError

T = TypeVar("T")

SENSOR_NODE_NAME = "empose_sensor"
ESTIMATOR_NODE_NAME = "empose_estimator"
USE_SIM_TIME = "use_sim_time"

_TYPES = (bool, int, float, str)


@dataclass(frozen=True)
class ParamSpec:
    """One declared parameter.

    Attributes:
        name: parameter name (also the dataclass field name).
        type: bool, int, float or str.
        default: default value (of ``type``).
        description: one sentence for ``ros2 param describe`` and the docs (units included).
        min, max: inclusive numeric range (int/float parameters) or None.
        choices: allowed values (str parameters) or None.
    """

    name: str
    type: type
    default: Any
    description: str
    min: float | None = None
    max: float | None = None
    choices: tuple[str, ...] | None = None

    @property
    def constraints(self) -> str:
        """Human-readable constraints (``ParameterDescriptor.additional_constraints``)."""
        parts = []
        if self.choices:
            parts.append("one of: " + ", ".join(self.choices))
        if self.min is not None or self.max is not None:
            lo = "-inf" if self.min is None else _fmt(self.min)
            hi = "inf" if self.max is None else _fmt(self.max)
            parts.append(f"range [{lo}, {hi}]")
        return "; ".join(parts)


def _fmt(v: float) -> str:
    return str(int(v)) if float(v).is_integer() else repr(float(v))


def param(default: Any, description: str, *, min: float | None = None, max: float | None = None,
          choices: Sequence[str] | None = None) -> Any:
    """A dataclass field declaring a node parameter (see :class:`ParamSpec`)."""
    return dataclasses.field(default=default, metadata={
        "description": description, "min": min, "max": max,
        "choices": tuple(choices) if choices is not None else None})


def param_specs(cls: type) -> tuple[ParamSpec, ...]:
    """The :class:`ParamSpec` of every field of a parameter dataclass, in declaration order."""
    out = []
    for f in dataclasses.fields(cls):
        typ = type(f.default)
        if typ not in _TYPES:
            raise TypeError(f"{cls.__name__}.{f.name}: parameter default must be bool/int/float/str")
        md = f.metadata
        out.append(ParamSpec(f.name, typ, f.default, md.get("description", ""), md.get("min"), md.get("max"),
                             md.get("choices")))
    return tuple(out)


def _coerce(spec: ParamSpec, value: Any, source: str) -> Any:
    where = f"parameter '{spec.name}' ({source})"
    t = spec.type
    if t is bool:
        if isinstance(value, bool):
            v: Any = value
        elif isinstance(value, str) and value.strip().lower() in ("true", "false"):
            v = value.strip().lower() == "true"
        else:
            raise InputError(f"{where}: expected true or false, got {value!r}")
    elif t is int:
        if isinstance(value, bool):
            raise InputError(f"{where}: expected an integer, got {value!r}")
        if isinstance(value, int):
            v = value
        elif isinstance(value, str) and re.fullmatch(r"\s*[+-]?\d+\s*", value):
            v = int(value)
        else:
            raise InputError(f"{where}: expected an integer, got {value!r}")
    elif t is float:
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise InputError(f"{where}: expected a number, got {value!r}")
        try:
            v = float(value)
        except ValueError:
            raise InputError(f"{where}: expected a number, got {value!r}") from None
        if not math.isfinite(v):
            raise InputError(f"{where}: expected a finite number, got {value!r}")
    else:
        if isinstance(value, bool) or not isinstance(value, (str, int, float)):
            raise InputError(f"{where}: expected a string, got {value!r}")
        v = value if isinstance(value, str) else str(value)  # YAML reads `sensors: 12` as an int
    if spec.choices is not None and v not in spec.choices:
        raise InputError(f"{where}: {v!r} is not one of {list(spec.choices)}")
    if spec.min is not None and v < spec.min:
        raise InputError(f"{where}: {v!r} is below the minimum {_fmt(spec.min)}")
    if spec.max is not None and v > spec.max:
        raise InputError(f"{where}: {v!r} is above the maximum {_fmt(spec.max)}")
    return v


def resolve(cls: type[T], values: Mapping[str, Any] | None = None, source: str = "parameters") -> T:
    """Build a parameter dataclass from ``values`` (missing names keep their defaults).

    Args:
        cls: :class:`SensorParams` or :class:`EstimatorParams`.
        values: name -> value (strings are parsed for bool/int/float parameters).
        source: where the values came from, named in error messages (e.g. a YAML path).

    Raises:
        InputError: an unknown name (the message lists the valid ones), a value of the wrong type,
            outside its range, or not among its choices.
    """
    specs = {s.name: s for s in param_specs(cls)}
    values = dict(values or {})
    unknown = sorted(set(values) - set(specs))
    if unknown:
        raise InputError(f"unknown parameter(s) {unknown} ({source}); {cls.__name__} has: {sorted(specs)}")
    out = cls(**{k: _coerce(specs[k], v, source) for k, v in values.items()})
    check = getattr(out, "check", None)
    if check is not None:
        check()
    return out


def as_dict(params: Any) -> dict[str, Any]:
    """name -> value of a parameter dataclass instance."""
    return {f.name: getattr(params, f.name) for f in dataclasses.fields(params)}


def parse_value(text: str) -> Any:
    """A ``--param`` value as YAML reads it (``120`` -> int, ``true`` -> bool, ``a,b`` -> str)."""
    import yaml

    if text.strip() == "":
        return ""
    try:
        v = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    return v if isinstance(v, (bool, int, float, str)) else text


def parse_assignments(items: Sequence[str] | None, source: str = "--param") -> dict[str, Any]:
    """``["rate:=120", "loop:=false"]`` -> ``{"rate": 120, "loop": False}`` (ROS ``-p name:=value`` syntax).

    Raises:
        InputError: an item without ``:=`` or with an empty name.
    """
    out: dict[str, Any] = {}
    for item in items or []:
        if ":=" not in item:
            raise InputError(f"{source} {item!r}: expected name:=value (e.g. rate:=120)")
        name, raw = item.split(":=", 1)
        name = name.strip()
        if not name:
            raise InputError(f"{source} {item!r}: empty parameter name")
        out[name] = parse_value(raw)
    return out


def _flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, Mapping):
            out.update(_flatten(v, key + "."))
        else:
            out[key] = v
    return out


def _node_keys(node_name: str, namespace: str) -> list[str]:
    ns = "/" + namespace.strip("/") if namespace.strip("/") else ""
    full = f"{ns}/{node_name}"
    return [node_name, "/" + node_name, full, full.lstrip("/")]


def load_params_file(path: str | Path, node_name: str, namespace: str = "") -> dict[str, Any]:
    """Parameters for one node from a ROS 2 parameter YAML file.

    The layout is ROS 2's: top-level keys are node names (``empose_estimator``, ``/ns/empose_estimator``)
    or the wildcard ``/**``; under each, ``ros__parameters:`` holds the (possibly nested, dot-joined)
    names. Wildcard entries are applied first, then the node's own entries.

    Raises:
        DataFileError: the file is missing, not YAML, or an entry lacks ``ros__parameters``.
    """
    import yaml

    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise DataFileError(f"{p}: cannot read parameter file ({exc.strerror or exc})") from None
    try:
        data = yaml.safe_load(text) or {}
    except yaml.YAMLError as exc:
        raise DataFileError(f"{p}: not valid YAML ({exc})") from None
    if not isinstance(data, dict):
        raise DataFileError(f"{p}: expected a mapping of node names at the top level")
    out: dict[str, Any] = {}
    for key in ["/**", "**"] + _node_keys(node_name, namespace):
        entry = data.get(key)
        if entry is None:
            continue
        if not isinstance(entry, dict) or "ros__parameters" not in entry:
            raise DataFileError(f"{p}: entry {key!r} has no 'ros__parameters' mapping")
        params = entry["ros__parameters"] or {}
        if not isinstance(params, dict):
            raise DataFileError(f"{p}: {key}.ros__parameters must be a mapping")
        out.update(_flatten(params))
    return out


def split_runtime_params(values: Mapping[str, Any], source: str = "parameters") -> tuple[dict[str, Any], bool]:
    """Separate ``use_sim_time`` (a runtime parameter) from the node's own parameters.

    Returns:
        (the other parameters, use_sim_time).
    """
    rest = dict(values)
    raw = rest.pop(USE_SIM_TIME, False)
    spec = ParamSpec(USE_SIM_TIME, bool, False, "")
    return rest, bool(_coerce(spec, raw, source))


def parse_pose(text: str, name: str) -> tuple[tuple[float, float, float], tuple[float, float, float, float]]:
    """``"x y z qx qy qz qw"`` (metres; unit quaternion (x, y, z, w); commas allowed) -> (xyz, xyzw).

    Raises:
        InputError: not 7 finite numbers, or the quaternion is not unit length (|1 - |q|| > 1e-3).
    """
    parts = [p for p in re.split(r"[\s,]+", text.strip()) if p]
    try:
        vals = [float(p) for p in parts]
    except ValueError:
        vals = []
    if len(vals) != 7 or not all(math.isfinite(v) for v in vals):
        raise InputError(f"parameter '{name}': {text!r} is not 'x y z qx qy qz qw' (7 numbers)")
    n = math.sqrt(sum(v * v for v in vals[3:]))
    if abs(n - 1.0) > 1e-3:
        raise InputError(f"parameter '{name}': quaternion (qx, qy, qz, qw) has norm {n:.6g}, expected 1")
    return (vals[0], vals[1], vals[2]), (vals[3] / n, vals[4] / n, vals[5] / n, vals[6] / n)


def _check_name(value: str, name: str) -> None:
    if not re.fullmatch(r"[A-Za-z_~/{}][A-Za-z0-9_/~{}]*", value):
        raise InputError(f"parameter '{name}': {value!r} is not a valid ROS topic name")


def _check_frame(value: str, name: str, allow_empty: bool = False) -> None:
    if not value and allow_empty:
        return
    if not value or value.startswith("/") or re.search(r"\s", value):
        raise InputError(f"parameter '{name}': frame id {value!r} must be non-empty, without spaces or a "
                         "leading '/' (tf2 rejects those)")


# ----------------------------------------------------------------------------------------------------------
# the nodes

_RELIABILITY = ("reliable", "best_effort")
SOURCES = ("simulator", "file", "driver")


@dataclass(frozen=True)
class SensorParams:
    """Parameters of the sensor node (``empose_sensor``)."""

    source: str = param("simulator", "Where tracker frames come from: the live simulator (procedural motion, "
                        "virtual sensors, EM noise), an EM-POSE file or folder, or a driver plug-in.",
                        choices=SOURCES)
    rate: float = param(0.0, "Publishing rate in Hz; 0 = the source's own rate (simulator 120 Hz, a file its "
                        "stored fps or file_fps, a driver its nominal rate). Simulator and files are "
                        "resampled to it (positions linear, rotations slerp).", min=0.0, max=1000.0)
    sensors: str = param("12", "Sensors to publish: '12', '6' or comma-separated names "
                         "(empose_core.sensors.SENSOR_NAMES, aliases accepted).")
    frame_id: str = param("em_source_smpl", "Frame of the published poses (header.frame_id): the EM source "
                          "frame in SMPL axes (y up), as the estimator expects.")
    topic: str = param("trackers", "TrackerArray output topic.")
    publish_pose_array: bool = param(True, "Also publish the valid sensors as geometry_msgs/PoseArray "
                                     "(for RViz).")
    pose_array_topic: str = param("trackers/poses", "PoseArray output topic.")
    viz_rate: float = param(30.0, "Rate of the PoseArray in Hz (0 = every frame).", min=0.0, max=1000.0)
    qos_depth: int = param(10, "History depth of the TrackerArray publisher (keep-last).", min=1, max=10000)
    qos_reliability: str = param("reliable", "Reliability of the TrackerArray publisher (reliable matches "
                                 "reliable and best-effort subscribers).", choices=_RELIABILITY)
    loop: bool = param(True, "Start over at the end of the file list / simulator clip list.")
    file_path: str = param("", "source=file: an EM-POSE *_clean.npz sequence or a folder of them "
                           "(played in name order).")
    file_fps: float = param(0.0, "source=file: frame rate of the files in Hz; 0 = the rate stored in the file, "
                            "else 30 Hz (the released EM-POSE files store none).", min=0.0, max=1000.0)
    sim_actions: str = param("arms,walking,lunges,jumping_jacks", "source=simulator: comma-separated actions "
                             "played in turn (empose_core.data.motion.ACTION_NAMES).")
    sim_clip_s: float = param(10.0, "source=simulator: seconds per generated clip.", min=4.0, max=600.0)
    sim_seed: int = param(0, "source=simulator: random seed (subject shape, offsets, motion, noise).", min=0,
                          max=2 ** 31 - 1)
    sim_noise: str = param("default", "source=simulator: EM noise profile "
                           "(empose_core.sensors.noise profiles: none, paper, default, realistic_dropouts, harsh).")
    sim_offsets: bool = param(True, "source=simulator: strap the sensors with random subject offsets (else on "
                              "the skin).")
    driver: str = param("", "source=driver: the plug-in as 'package.module:ClassName' (a TrackerDriver "
                        "subclass, empose_ros.drivers.base).")
    driver_config: str = param("", "source=driver: YAML mapping passed to the driver's constructor as keyword "
                               "arguments, e.g. '{port: /dev/ttyUSB0}'.")
    diagnostics_period: float = param(1.0, "Period of /diagnostics in seconds (0 = off).", min=0.0, max=3600.0)

    def check(self) -> None:
        """Cross-field checks (raises InputError)."""
        _check_frame(self.frame_id, "frame_id")
        _check_name(self.topic, "topic")
        _check_name(self.pose_array_topic, "pose_array_topic")
        if self.source == "file" and not self.file_path:
            raise InputError("parameter 'file_path': required with source=file (an EM-POSE *_clean.npz or a "
                             "folder of them)")
        if self.source == "driver" and not re.fullmatch(r"[\w.]+:\w+", self.driver):
            raise InputError(f"parameter 'driver': {self.driver!r}; with source=driver give the plug-in as "
                             "'package.module:ClassName'")
        if self.source == "simulator" and self.rate > 240.0:
            raise InputError(f"parameter 'rate': {self.rate} Hz; the simulator runs at up to 240 Hz")


@dataclass(frozen=True)
class EstimatorParams:
    """Parameters of the estimator node (``empose_estimator``)."""

    model: str = param("", "Checkpoint: a directory, an 'empose train' run directory, or a shipped "
                       "checkpoint name (required).")
    calibration: str = param("", "The subject's EM-POSE <subject>_offsets.npz ('' = sensors on the skin).")
    fallback_model: str = param("", "A two-stage denoiser checkpoint (e.g. two_stage_12) run alongside the model, "
                                "used while one of the model's sensors is missing ('' = off).")
    fallback_mode: str = param("fill", "How the denoiser is used: 'fill' (its virtual sensors stand in for the "
                               "missing ones in the model's fit; better on the test set, docs/two-stage.md) or "
                               "'replace' (its estimate takes over, cross-faded).", choices=("fill", "replace"))
    fallback_fill_weight: float = param(0.5, "Weight of a filled-in sensor in the model's fit (a measured one has "
                                        "1; fallback_mode 'fill').", min=0.0, max=1.0)
    sensors: str = param("", "Sensor order of incoming frames ('12', '6' or names); '' = the names carried by "
                         "each TrackerArray.")
    device: str = param("cpu", "Torch device of the model ('cpu', 'cuda', 'cuda:1').")
    threads: int = param(1, "Torch intra-op threads used for one frame.", min=1, max=256)
    compile: bool = param(False, "torch.compile the per-frame path at start-up (about 1 min; roughly halves "
                          "the latency; falls back to eager when no compiler is available).")
    weights: str = param("float32", "Weight format of the per-frame path: 'float32' (as trained) or 'int8' "
                         "(weight-only int8 LSTM and LGD matrices, CPU only: faster at batch 1; LGD RNN joints "
                         "differ from float32 by under 1 mm on average; docs/streaming.md).",
                         choices=("float32", "int8"))
    bad_reading: str = param("sensor", "A NaN or non-unit-quaternion reading marked valid drops that sensor "
                             "('sensor') or the whole frame ('frame').", choices=("sensor", "frame"))
    reset_gap_s: float = param(0.5, "A gap in the stream longer than this (s) resets the estimator.", min=0.0,
                               max=3600.0)
    shape_warmup_s: float = param(2.0, "Seconds of free shape estimation before the shape is frozen.", min=0.0,
                                  max=3600.0)
    transition_frames: int = param(4, "Frames of the cross-fade when sensors drop out or come back.", min=0,
                                   max=1000)
    reset_on_backwards_s: float = param(1.0, "A stamp this many seconds before the previous one (a bag loop) "
                                        "resets the estimator instead of being rejected.", min=0.0, max=1e6)
    max_input_age_s: float = param(0.0, "Skip frames older than this on arrival (ROS clock minus stamp, s) to "
                                   "catch up after a stall, publishing them as invalid ('stale_input'); 0 = "
                                   "process every frame.", min=0.0, max=3600.0)
    input_topic: str = param("trackers", "TrackerArray input topic.")
    input_qos_depth: int = param(5, "History depth of the TrackerArray subscription.", min=1, max=10000)
    input_qos_reliability: str = param("best_effort", "Reliability of the TrackerArray subscription "
                                       "(best_effort = the sensor-data profile).", choices=_RELIABILITY)
    output_qos_depth: int = param(10, "History depth of the estimate, joint-state, teleop and marker "
                                  "publishers.", min=1, max=10000)
    output_qos_reliability: str = param("reliable", "Reliability of those publishers.", choices=_RELIABILITY)
    estimate_topic: str = param("body_estimate", "empose_msgs/BodyEstimate output topic.")
    tracker_frame: str = param("em_source_smpl", "Frame of the incoming poses and of every body output (SMPL "
                               "axes: y up).")
    em_source_frame: str = param("em_source", "The EM source frame in REP-103 axes (x forward, y left, z up); "
                                 "parent of tracker_frame.")
    publish_alignment: bool = param(True, "Publish the fixed SMPL y-up -> REP-103 z-up rotation "
                                    "em_source_frame -> tracker_frame on /tf_static.")
    world_frame: str = param("", "If set, also publish world_frame -> em_source_frame on /tf_static "
                             "(leave empty when another node, e.g. static_transform_publisher, does).")
    world_to_em_source: str = param("0 0 0 0 0 0 1", "Pose of em_source_frame in world_frame: "
                                    "'x y z qx qy qz qw' (metres, quaternion (x, y, z, w)).")
    publish_tf: bool = param(True, "Publish every body joint on /tf (one TFMessage per frame) under tf_prefix.")
    tf_prefix: str = param("empose/", "Prefix of the direct TF joint frames (e.g. 'empose/left_wrist').")
    publish_urdf: bool = param(True, "Publish the URDF human on urdf_topic, its joint states, and the TF of "
                               "its root link (urdf_frame_prefix + 'pelvis').")
    urdf_topic: str = param("robot_description", "std_msgs/String topic of the URDF (transient local).")
    joint_states_topic: str = param("joint_states", "sensor_msgs/JointState topic (3 revolute joints per SMPL "
                                    "joint).")
    urdf_frame_prefix: str = param("empose_urdf/", "Frame prefix of the URDF links; give robot_state_publisher "
                                   "the same frame_prefix. Must differ from tf_prefix.")
    urdf_update_tolerance: float = param(0.005, "Republish the URDF when a link offset of the current shape "
                                         "differs by more than this (m).", min=1e-5, max=1.0)
    publish_teleop: bool = param(True, "Publish geometry_msgs/PoseStamped targets of the wrists and the head "
                                 "(valid frames only).")
    teleop_topic_prefix: str = param("teleop/", "Teleop target topics: <prefix>left_wrist, <prefix>right_wrist, "
                                     "<prefix>head.")
    teleop_frame: str = param("em_source", "Frame of the teleop targets: tracker_frame, em_source_frame, or any "
                              "frame whose pose of em_source_frame is teleop_transform.")
    teleop_transform: str = param("0 0 0 0 0 0 1", "Pose of em_source_frame in teleop_frame "
                                  "'x y z qx qy qz qw' (used when teleop_frame is neither tracker_frame nor "
                                  "em_source_frame).")
    markers_topic: str = param("body_markers", "visualization_msgs/MarkerArray of the skeleton and the sensors.")
    viz_rate: float = param(30.0, "Rate of the MarkerArray in Hz (0 = every frame).", min=0.0, max=1000.0)
    diagnostics_period: float = param(1.0, "Period of /diagnostics in seconds (0 = off).", min=0.0, max=3600.0)

    def check(self) -> None:
        """Cross-field checks (raises InputError)."""
        for name in ("tracker_frame", "em_source_frame"):
            _check_frame(getattr(self, name), name)
        _check_frame(self.world_frame, "world_frame", allow_empty=True)
        _check_frame(self.teleop_frame, "teleop_frame")
        for name in ("input_topic", "estimate_topic", "urdf_topic", "joint_states_topic", "markers_topic"):
            _check_name(getattr(self, name), name)
        if self.teleop_topic_prefix:
            _check_name(self.teleop_topic_prefix.rstrip("/") or "x", "teleop_topic_prefix")
        if self.tracker_frame == self.em_source_frame:
            raise InputError("parameters 'tracker_frame' and 'em_source_frame' must differ (they are linked by "
                             "the SMPL y-up -> REP-103 rotation)")
        if self.world_frame and self.world_frame in (self.tracker_frame, self.em_source_frame):
            raise InputError(f"parameter 'world_frame': {self.world_frame!r} is already tracker_frame or "
                             "em_source_frame")
        if self.publish_tf and self.publish_urdf and self.tf_prefix == self.urdf_frame_prefix:
            raise InputError(f"parameters 'tf_prefix' and 'urdf_frame_prefix' are both {self.tf_prefix!r}: the "
                             "direct TF and the URDF links would publish the same frames (set another prefix "
                             "or publish_tf:=false)")
        for name in ("tf_prefix", "urdf_frame_prefix"):
            if re.search(r"\s", getattr(self, name)) or getattr(self, name).startswith("/"):
                raise InputError(f"parameter '{name}': {getattr(self, name)!r} must have no spaces or leading '/'")
        parse_pose(self.world_to_em_source, "world_to_em_source")
        parse_pose(self.teleop_transform, "teleop_transform")


# ----------------------------------------------------------------------------------------------------------
# docs and files


def markdown_table(cls: type) -> str:
    """The parameter table of a node for ``docs/ros.md`` (name, type, default, constraints, description)."""
    rows = ["| Parameter | Type | Default | Constraints | Description |", "|---|---|---|---|---|"]
    for s in param_specs(cls):
        default = repr(s.default) if s.type is str else str(s.default).lower() if s.type is bool else str(s.default)
        rows.append(f"| `{s.name}` | {s.type.__name__} | `{default}` | {s.constraints or '-'} | "
                    f"{s.description.replace('|', '/')} |")
    return "\n".join(rows)


def params_yaml(params: Any, node_name: str, comments: bool = True) -> str:
    """A ROS 2 parameter YAML file (``<node>: ros__parameters: ...``) for a parameter dataclass instance."""
    import yaml

    lines = [f"{node_name}:", "  ros__parameters:"]
    specs = {s.name: s for s in param_specs(type(params))}
    for name, value in as_dict(params).items():
        if comments:
            lines.append(f"    # {specs[name].description}")
        dumped = yaml.safe_dump({name: value}, default_flow_style=True, width=10_000).strip()
        lines.append("    " + dumped[1:-1].strip())
    return "\n".join(lines) + "\n"
