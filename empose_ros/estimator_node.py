"""The estimator node: TrackerArray in, full-body estimate out, one output set per tracker frame.

Runs :class:`empose_core.streaming.StreamingEstimator` on every ``empose_msgs/TrackerArray`` and publishes,
stamped with the **tracker frame's capture stamp** (parameters: :class:`~empose_ros.params.EstimatorParams`):

==========================  =================================  ==========================================
topic (default)             type                               when / content
==========================  =================================  ==========================================
``body_estimate``           empose_msgs/BodyEstimate           every frame (first, for low latency);
                                                               ``valid`` false with ``invalid_reason``
                                                               for frames without a usable estimate;
                                                               ``latency`` = ROS clock at publishing
                                                               minus the tracker stamp (>= 0)
``/tf``                     tf2_msgs/TFMessage                 valid frames: one message with every body
                                                               joint ``<tf_prefix><joint>`` (pelvis under
                                                               ``tracker_frame``, each joint under its SMPL
                                                               parent) and the URDF root
                                                               ``<urdf_frame_prefix>pelvis``
``joint_states``            sensor_msgs/JointState             valid frames: the 63 revolute angles of the
                                                               URDF human (:mod:`empose_ros.urdf`)
``robot_description``       std_msgs/String (transient local)  the URDF of the current shape: at start
                                                               (mean shape), then when a link moves by
                                                               more than ``urdf_update_tolerance``
``teleop/left_wrist``,      geometry_msgs/PoseStamped          valid frames: the joint's pose in
``teleop/right_wrist``,                                        ``teleop_frame``
``teleop/head``
``body_markers``            visualization_msgs/MarkerArray     valid frames at ``viz_rate``: skeleton lines,
                                                               joint spheres, sensor spheres
``/tf_static``              tf2_msgs/TFMessage (transient      once: ``em_source_frame -> tracker_frame``
                            local)                             (:data:`SMPL_TO_REP103_QUATERNION`) and, if
                                                               ``world_frame`` is set, ``world_frame ->
                                                               em_source_frame``
``/diagnostics``            diagnostic_msgs/DiagnosticArray    every ``diagnostics_period`` s: input rate,
                                                               dropped frames, missing sensors, bad-input
                                                               counters, validity, latency
==========================  =================================  ==========================================

**The SMPL y-up -> REP-103 z-up alignment.** The body lives in SMPL axes (x = the subject's left at heading
0, y up, z forward); REP-103 frames have x forward, y left, z up. The static transform
``em_source_frame -> tracker_frame`` has the rotation whose columns are the SMPL axes written in REP-103
coordinates: SMPL x -> REP y, SMPL y -> REP z, SMPL z -> REP x, i.e. ``R = [[0, 0, 1], [1, 0, 0], [0, 1, 0]]``
(a point p in SMPL axes is ``R p`` in REP-103 axes), a rotation of 120 deg about (1, 1, 1)/sqrt(3),
quaternion (x, y, z, w) = (0.5, 0.5, 0.5, 0.5). Same origin (no translation).

Joint states, teleop targets and markers are built only while someone subscribes (checked every 0.5 s);
the estimate, ``/tf``, ``robot_description`` and ``/tf_static`` are always published.

**Frames have one publisher each.** The direct TF (``tf_prefix``, default ``empose/``) is primary; the
URDF + JointState path is for robot_state_publisher with ``frame_prefix`` = ``urdf_frame_prefix``
(default ``empose_urdf/``); the node refuses equal prefixes (or set ``publish_tf:=false``).

**Bad input never crashes the node and never produces NaN.** Every cause (wrong sensor names or count,
NaN poses, non-unit quaternions, stamps going backwards or repeating, bursts of frames far faster than
the stream's rate, empty arrays, dropped frames, a frame_id other than ``tracker_frame``) is logged once
and then counted (``/diagnostics`` shows the counters). A sensor with a NaN pose or a non-unit quaternion
is dropped from the frame (``bad_reading:=sensor``) or invalidates it (``frame``). A frame without a usable
estimate yields a BodyEstimate with ``valid`` false (empty ``betas``, ``body_pose`` and joints; the root
fields hold the estimator's held estimate, never NaN) and no TF, joint state, teleop target or marker, so
no stale pose is ever published as fresh. A stamp more than ``reset_on_backwards_s`` before the previous
one (a bag loop) resets the estimator. With ``max_input_age_s`` > 0, frames that are older than that on
arrival (an overloaded CPU) are skipped as invalid (``stale_input``) so that the latency stays bounded;
by default every frame is processed.
"""
from __future__ import annotations

import time
from collections import deque
from typing import Any, Sequence

import numpy as np
import torch

from empose_core.bodymodel.skeleton import SMPL_BODY_JOINT_NAMES, SMPL_BODY_PARENTS
from empose_core.errors import InputError
from empose_ros import qos
from empose_ros.params import ESTIMATOR_NODE_NAME, EstimatorParams, parse_pose
from empose_ros.runtime import NS_PER_S, Runtime, messages

TRACKER_ARRAY = "empose_msgs/msg/TrackerArray"
BODY_ESTIMATE = "empose_msgs/msg/BodyEstimate"
JOINT_STATE = "sensor_msgs/msg/JointState"
TF_MESSAGE = "tf2_msgs/msg/TFMessage"
POSE_STAMPED = "geometry_msgs/msg/PoseStamped"
MARKER_ARRAY = "visualization_msgs/msg/MarkerArray"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
STRING = "std_msgs/msg/String"

#: Columns = the SMPL axes (x left, y up, z forward) in REP-103 coordinates (x forward, y left, z up).
SMPL_TO_REP103_ROTATION = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
#: The same rotation as a quaternion (x, y, z, w): 120 deg about (1, 1, 1) / sqrt(3).
SMPL_TO_REP103_QUATERNION = (0.5, 0.5, 0.5, 0.5)
#: Joints with teleop PoseStamped targets.
TELEOP_JOINTS = ("left_wrist", "right_wrist", "head")

NUM_JOINTS = 22
MARKER_LINE_LIST, MARKER_SPHERE_LIST = 5, 7  # visualization_msgs/Marker types
QUATERNION_TOL = 1e-3
BURST_FACTOR = 0.2   # BURST_FRAMES steps averaging below 20 % of the typical step count as a burst
BURST_FRAMES = 5
STALE_AFTER_S = 2.0
URDF_CHECK_PERIOD_NS = NS_PER_S // 2  # how often the shape is compared with the published URDF
SUBSCRIBERS_CHECK_S = 0.5  # how often optional outputs look for subscribers
_PARENTS = np.array(SMPL_BODY_PARENTS)


def _quat_np(m: np.ndarray) -> np.ndarray:
    from empose_core.rotations import matrix_to_quaternion

    return matrix_to_quaternion(torch.from_numpy(np.ascontiguousarray(m, dtype=np.float64))).numpy()


def output_frames(p: EstimatorParams, joint_names: Sequence[str]) -> tuple[tuple[str, ...], tuple[str, ...], str]:
    """TF child frames of the joints, their parents (the root's parent is the tracker frame) and the
    URDF root frame, for the given parameters."""
    children = tuple(p.tf_prefix + n for n in joint_names)
    parents = (p.tracker_frame,) + tuple(p.tf_prefix + joint_names[k] for k in SMPL_BODY_PARENTS[1:len(joint_names)])
    return children, parents, p.urdf_frame_prefix + "pelvis"


def teleop_transform(p: EstimatorParams) -> tuple[np.ndarray, np.ndarray]:
    """Rotation ``(3, 3)`` and translation ``(3,)`` (m) taking tracker-frame (SMPL, y-up) points to
    the teleop frame: identity for the tracker frame itself, the SMPL -> REP-103 rotation for the EM
    source frame, and ``teleop_transform`` on top of that for any other frame."""
    if p.teleop_frame == p.tracker_frame:
        return np.eye(3), np.zeros(3)
    r, t = SMPL_TO_REP103_ROTATION.copy(), np.zeros(3)
    if p.teleop_frame != p.em_source_frame:
        from empose_core.rotations import quaternion_to_matrix

        xyz, q = parse_pose(p.teleop_transform, "teleop_transform")
        r_te = quaternion_to_matrix(torch.tensor(q, dtype=torch.float64)).numpy()
        r, t = r_te @ r, np.array(xyz)
    return r, t


def static_transforms(p: EstimatorParams, stamp: int) -> list:
    """The ``/tf_static`` transforms (``StampedTransform`` list): EM source -> tracker (SMPL) frame
    alignment and world -> EM source, each if configured; ``stamp`` in ns."""
    from empose_ros.msgs.convert import StampedTransform

    tfs = []
    if p.publish_alignment:
        tfs.append(StampedTransform(stamp, p.em_source_frame, p.tracker_frame, np.zeros(3),
                                    np.array(SMPL_TO_REP103_QUATERNION)))
    if p.world_frame:
        xyz, q = parse_pose(p.world_to_em_source, "world_to_em_source")
        tfs.append(StampedTransform(stamp, p.world_frame, p.em_source_frame, np.array(xyz), np.array(q)))
    return tfs


def make_estimator(p: EstimatorParams) -> Any:
    """The :class:`~empose_core.streaming.StreamingEstimator` the parameters describe.

    Raises:
        InputError: no model given; ModelFileError / DataFileError from loading model or calibration.
    """
    from empose_core.streaming import StreamingEstimator

    if not p.model:
        raise InputError("parameter 'model': required; give a checkpoint directory, an 'empose train' run "
                         "directory or a shipped checkpoint name (e.g. model:=runs/lgd_rnn_12)")
    kw = dict(calibration=p.calibration or None, sensors=p.sensors or None, device=p.device, threads=p.threads,
              shape_warmup_s=p.shape_warmup_s, reset_gap_s=p.reset_gap_s, bad_reading=p.bad_reading,
              compile=p.compile, weights=p.weights)
    fallback = None
    if p.fallback_model:
        from empose_core.streaming.two_stage import TwoStageFallback

        # the fade happens once, in the primary stream
        fallback = TwoStageFallback(p.fallback_model, mode=p.fallback_mode, fill_weight=p.fallback_fill_weight,
                                    transition_frames=0, **kw)
    return StreamingEstimator(p.model, transition_frames=p.transition_frames, fallback=fallback, **kw)


class _Window:
    """Per-diagnostics-window statistics."""

    def __init__(self) -> None:
        self.frames = 0
        self.valid = 0
        self.first_stamp: int | None = None
        self.last_stamp: int | None = None
        self.proc_s: list[float] = []
        self.latency_s: list[float] = []
        self.dropped = 0
        self.missing: dict[str, int] = {}
        self.reasons: dict[str, int] = {}
        self.conf = 0.0


class EstimatorNode:
    """Body estimator (module docstring).

    Args:
        runtime: the :class:`~empose_ros.runtime.Runtime`.
        estimator: a ready :class:`~empose_core.streaming.StreamingEstimator` (else built from the
            parameters ``model``, ``calibration``, ``sensors``, ``device``, ``threads``, ...).

    Raises:
        EmposeError: bad parameters, or the model / calibration cannot be loaded.
    """

    def __init__(self, runtime: Runtime, estimator: Any = None) -> None:
        from empose_ros.urdf import URDF_JOINT_NAMES

        self.rt = runtime
        self.log = runtime.logger
        self.p: EstimatorParams = runtime.parameters(EstimatorParams)
        p = self.p
        self.est = estimator if estimator is not None else make_estimator(p)
        torch.set_num_threads(p.threads)  # the node's own tensor maths runs between estimator steps too
        self.body_model = self.est.estimator.body_model
        self.model_name = str(getattr(self.body_model.data, "name", "") or self.body_model.model_type)
        self.model_sensors: tuple[str, ...] = tuple(self.est.model_sensors)
        self.joint_names = SMPL_BODY_JOINT_NAMES[:NUM_JOINTS]
        self.urdf_joint_names = URDF_JOINT_NAMES

        # frames
        self.tf_children, self.tf_parents, self.urdf_root_frame = output_frames(p, self.joint_names)
        self.teleop_r, self.teleop_t = teleop_transform(p)
        self.teleop_idx = tuple(self.joint_names.index(n) for n in TELEOP_JOINTS)

        # publishers
        out = qos.publisher_qos(p.output_qos_depth, p.output_qos_reliability)
        self.pub_estimate = runtime.create_publisher(p.estimate_topic, BODY_ESTIMATE, out)
        self.pub_tf = runtime.create_publisher("/tf", TF_MESSAGE, qos.TF) if (p.publish_tf or p.publish_urdf) \
            else None
        self.pub_static = runtime.create_publisher("/tf_static", TF_MESSAGE, qos.TF_STATIC)
        self.pub_joints = runtime.create_publisher(p.joint_states_topic, JOINT_STATE, out) if p.publish_urdf \
            else None
        self.pub_urdf = runtime.create_publisher(p.urdf_topic, STRING, qos.LATCHED) if p.publish_urdf else None
        self.pub_teleop = tuple(runtime.create_publisher(p.teleop_topic_prefix + n, POSE_STAMPED, out)
                                for n in TELEOP_JOINTS) if p.publish_teleop else ()
        self.pub_markers = runtime.create_publisher(p.markers_topic, MARKER_ARRAY, out)
        self.pub_diag = runtime.create_publisher("/diagnostics", DIAGNOSTIC_ARRAY, qos.DEFAULT) \
            if p.diagnostics_period > 0 else None

        # state
        self.frames = 0
        self.valid_frames = 0
        self.dropped_frames = 0
        self.last_stamp_ns: int | None = None
        self.last_counter: int | None = None
        self.last_input_wall: float | None = None
        self._steps: deque[int] = deque(maxlen=64)
        self._viz_period_ns = int(NS_PER_S / p.viz_rate) if p.viz_rate > 0 else 0
        self._last_viz_ns = -(10 ** 18)
        self._urdf_offsets: np.ndarray | None = None
        self._urdf_betas: np.ndarray | None = None
        self._urdf_checked_ns = -(10 ** 18)
        self.urdf: str | None = None
        self._win = _Window()
        self.last_estimate: Any = None
        self._listeners: dict[int, tuple[float, bool]] = {}
        self._msgs = messages()
        self._BodyEstimate = self._msgs.types[BODY_ESTIMATE]
        self._JointState = self._msgs.types[JOINT_STATE]
        self._MarkerArray = self._msgs.types[MARKER_ARRAY]

        self._warm_up()
        self._publish_static()
        if self.pub_urdf is not None:
            self._update_urdf(np.zeros(10), force=True)
        self.sub = runtime.create_subscription(p.input_topic, TRACKER_ARRAY, self.on_trackers,
                                               qos.subscription_qos(p.input_qos_depth, p.input_qos_reliability))
        if self.pub_diag is not None:
            self.diag_timer = runtime.create_timer(p.diagnostics_period, self._diagnostics)
        self.log.info(f"{ESTIMATOR_NODE_NAME}: model {self.est.model_source} ({self.est.kind}, sensors "
                      f"{','.join(self.model_sensors)}) on {p.device}; input {self.sub.topic} "
                      f"({self.sub.qos.describe()}); outputs in frame '{p.tracker_frame}'")

    def _warm_up(self, frames: int = 8) -> None:
        """Run a few synthetic frames through the estimator (and the output maths), then reset it, so the
        first real frames do not pay torch's first-call costs and start the stream with a backlog."""
        from empose_core.streaming.types import StreamStats, TrackerInput
        from empose_ros.urdf import joint_angles_from_pose

        s = len(self.model_sensors)
        quat = np.tile([0.0, 0.0, 0.0, 1.0], (s, 1))
        for k in range(frames):
            out = self.est.step(TrackerInput(1.0 + 0.01 * k, np.zeros((s, 3)), quat, np.ones(s, bool),
                                             self.model_sensors))
            joint_angles_from_pose(out.pose)
            _quat_np(out.joint_orientations.double().numpy())
        self.est.reset()
        self.est.stats = StreamStats()

    # -- static outputs ---------------------------------------------------------------------------------
    def _publish_static(self) -> None:
        from empose_ros.msgs.convert import tf_message

        tfs = static_transforms(self.p, max(self.rt.clock.now_ns(), 0))
        if tfs:
            self.pub_static.publish(tf_message(tfs))

    def _update_urdf(self, betas: np.ndarray, force: bool = False) -> None:
        from empose_ros.msgs.convert import string_msg
        from empose_ros.urdf import human_urdf, link_offsets, rest_joints_for

        b = np.asarray(betas, dtype=np.float64)
        if not force and self._urdf_betas is not None and np.array_equal(b, self._urdf_betas):
            return
        rest = rest_joints_for(b, self.body_model)
        off = link_offsets(rest)
        self._urdf_betas = b.copy()
        if not force and self._urdf_offsets is not None and \
                np.abs(off - self._urdf_offsets).max() <= self.p.urdf_update_tolerance:
            return
        self._urdf_offsets = off
        self.urdf = human_urdf(rest)
        self.pub_urdf.publish(string_msg(self.urdf))

    # -- input ------------------------------------------------------------------------------------------
    def _parse(self, msg: Any) -> tuple[Any, list[str]]:
        """TrackerArray -> (TrackerInput, names of the model's sensors absent from the frame); logs causes."""
        from empose_core.sensors import canonical_sensor_name
        from empose_core.streaming.types import TrackerInput

        names = [str(n) for n in msg.names]
        n_pose, n_valid = len(msg.poses), len(msg.valid)
        pos = np.array([[q.pose.position.x, q.pose.position.y, q.pose.position.z] for q in msg.poses],
                       dtype=np.float64).reshape(n_pose, 3)
        quat = np.array([[q.pose.orientation.x, q.pose.orientation.y, q.pose.orientation.z, q.pose.orientation.w]
                         for q in msg.poses], dtype=np.float64).reshape(n_pose, 4)
        valid = np.array(msg.valid, dtype=bool).reshape(-1)
        where = f"TrackerArray frame {msg.frame}"
        if n_pose == 0 and not names:
            self.log.once("empty_frame", f"{where}: no sensors in the message")
        if not (len(names) == n_pose == n_valid):
            self.log.once("sensor_count", f"{where}: {len(names)} names, {n_pose} poses, {n_valid} valid flags "
                          "(lengths must be equal)")
            return TrackerInput(msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9, pos, quat, valid,
                                names), []
        if msg.header.frame_id != self.p.tracker_frame:
            self.log.once("frame_id", f"{where}: poses in frame {msg.header.frame_id!r}, expected "
                          f"{self.p.tracker_frame!r} (parameter tracker_frame); used as if in it")
        known = []
        for n in names:
            try:
                known.append(canonical_sensor_name(n))
            except Exception:
                self.log.once("sensor_names", f"{where}: unknown sensor name {n!r}")
                known.append(n)
        if len(set(known)) != len(known):
            self.log.once("duplicate_names", f"{where}: sensor names {names} repeat a sensor")
        finite = np.isfinite(pos).all(-1) & np.isfinite(quat).all(-1)
        bad = valid & ~finite
        if bad.any():
            self.log.once("nan_pose", f"{where}: NaN/inf pose of a valid sensor "
                          f"({', '.join(np.array(names)[bad][:3])}); "
                          + ("sensor dropped" if self.p.bad_reading == "sensor" else "frame invalid"))
        norm = np.linalg.norm(np.where(finite[:, None], quat, 0.0), axis=-1)
        badq = valid & finite & (np.abs(norm - 1.0) > QUATERNION_TOL)
        if badq.any():
            self.log.once("non_unit_quaternion", f"{where}: non-unit quaternion (norm {norm[badq][0]:.4g}) of a "
                          f"valid sensor; " + ("sensor dropped" if self.p.bad_reading == "sensor"
                                               else "frame invalid"))
        drop = bad | badq
        if drop.any():
            valid = valid & ~drop if self.p.bad_reading == "sensor" else np.zeros_like(valid)
        pos = np.where(valid[:, None], pos, 0.0)
        quat = np.where(valid[:, None], quat, np.array([0.0, 0.0, 0.0, 1.0]))
        present = set(k for k, v in zip(known, valid) if v)
        missing = [s for s in self.model_sensors if s not in set(known)]
        if missing:
            self.log.once("missing_sensors", f"{where}: the model's sensors {missing} are not in the frame")
        absent = [s for s in self.model_sensors if s not in present]
        stamp_s = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        return TrackerInput(stamp_s, pos, quat, valid, names), absent

    def _check_time(self, stamp_ns: int, counter: int) -> None:
        p = self.p
        if self.last_stamp_ns is not None:
            step = stamp_ns - self.last_stamp_ns
            if step < -p.reset_on_backwards_s * NS_PER_S:
                self.log.once("time_jump_back", f"stamp jumped back by {-step / NS_PER_S:.3f} s (bag loop?): "
                              "estimator reset", "info")
                self.est.reset()
                self.last_stamp_ns = None
                self.last_counter = None
                self._steps.clear()
                return
            if step < 0:
                self.log.once("stamp_backwards", f"frame {counter}: stamp {-step / 1e6:.3f} ms before the previous "
                              "frame; rejected")
            elif step == 0:
                self.log.once("stamp_repeated", f"frame {counter}: same stamp as the previous frame; rejected")
            else:
                self._steps.append(step)
                if len(self._steps) >= 16:
                    steps = list(self._steps)
                    typical = float(np.median(steps))
                    recent = float(np.mean(steps[-BURST_FRAMES:]))
                    if recent < BURST_FACTOR * typical:
                        self.log.once("burst", f"frame {counter}: the last {BURST_FRAMES} frames came "
                                      f"{recent / 1e6:.3f} ms apart, the stream's typical step is "
                                      f"{typical / 1e6:.3f} ms (burst)")
        if self.last_counter is not None:
            gap = counter - self.last_counter - 1
            if gap > 0:
                self.dropped_frames += gap
                self._win.dropped += gap
                self.log.once("dropped_frames", f"frame counter jumped from {self.last_counter} to {counter}: "
                              f"{gap} frame(s) dropped")
            elif gap < -1:
                self.log.once("frame_counter_reset", f"frame counter went back from {self.last_counter} to "
                              f"{counter}")

    def on_trackers(self, msg: Any) -> None:
        """Process one TrackerArray (the subscription callback; never raises for bad content)."""
        t0 = time.perf_counter()
        try:
            self._on_trackers(msg, t0)
        except Exception as exc:  # an estimator bug must not take the node down
            self.log.once("internal_error", f"frame {getattr(msg, 'frame', '?')} failed: "
                          f"{type(exc).__name__}: {exc}", "error")

    def _on_trackers(self, msg: Any, t0: float) -> None:
        stamp_ns = int(msg.header.stamp.sec) * NS_PER_S + int(msg.header.stamp.nanosec)
        counter = int(msg.frame)
        self.frames += 1
        self.last_input_wall = time.monotonic()
        w = self._win
        w.frames += 1
        frame, absent = self._parse(msg)
        self._check_time(stamp_ns, counter)
        age_s = (self.rt.clock.now_ns() - stamp_ns) / NS_PER_S
        if 0 < self.p.max_input_age_s < age_s and self.last_estimate is not None:
            # overloaded: drop the backlog instead of publishing ever older estimates
            self.log.once("stale_input", f"frame {counter} is {age_s * 1e3:.1f} ms old on arrival (more than "
                          "max_input_age_s): skipped to catch up")
            out, valid, reason = self.last_estimate, False, f"stale_input: {age_s * 1e3:.1f} ms old on arrival"
        else:
            out = self.est.step(frame)
            valid, reason = bool(out.valid), str(out.reason)
        arrays = (out.pose, out.betas, out.joints, out.joint_orientations, out.trans)
        if valid and not all(bool(torch.isfinite(a).all()) for a in arrays):
            valid, reason = False, "non_finite_output: the estimator produced NaN/inf"
        if not valid:
            key = reason.split(":")[0]
            w.reasons[key] = w.reasons.get(key, 0) + 1
            self.log.once("invalid:" + key, f"frame {counter}: no valid estimate ({reason})",
                          "info" if key == "no_reference" else "warning")
        for s in absent:
            w.missing[s] = w.missing.get(s, 0) + 1
        self._publish_estimate(out, valid, reason, stamp_ns, counter)
        if self.last_stamp_ns is None or stamp_ns > self.last_stamp_ns:
            self.last_stamp_ns = stamp_ns
        if self.last_counter is None or counter > self.last_counter or counter < self.last_counter - 1:
            self.last_counter = counter
        if valid:
            self.valid_frames += 1
            w.valid += 1
            w.conf += float(out.confidence)
            self._publish_body(out, frame, stamp_ns)
        w.first_stamp = stamp_ns if w.first_stamp is None else w.first_stamp
        w.last_stamp = stamp_ns
        w.proc_s.append(time.perf_counter() - t0)
        if not reason.startswith("stale_input"):
            self.last_estimate = out

    # -- outputs ----------------------------------------------------------------------------------------
    def _publish_estimate(self, out: Any, valid: bool, reason: str, stamp_ns: int, counter: int) -> None:
        from empose_core.rotations import axis_angle_to_quaternion

        m = self._msgs
        root_q = axis_angle_to_quaternion(out.pose[0].double()).numpy()
        trans = out.trans.double().numpy()
        if not (np.isfinite(root_q).all() and np.isfinite(trans).all()):
            root_q, trans = np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3)  # never NaN on the wire
        latency = max(self.rt.clock.now_ns() - stamp_ns, 0)
        self._win.latency_s.append(latency / NS_PER_S)
        v3 = m.Vector3(x=float(trans[0]), y=float(trans[1]), z=float(trans[2]))
        if valid:
            joints = out.joints.double().numpy()
            msg = self._BodyEstimate(
                header=m.header(stamp_ns, self.p.tracker_frame), model=self.model_name,
                betas=out.betas.numpy().astype(np.float32), root_orientation=m.quaternion(root_q),
                body_pose=out.pose[1:NUM_JOINTS].numpy().astype(np.float32).reshape(-1), root_translation=v3,
                joint_names=list(self.joint_names), joint_positions=[m.point(j) for j in joints], valid=True,
                invalid_reason="", confidence=float(np.float32(min(max(float(out.confidence), 0.0), 1.0))),
                estimator=str(out.path), latency=m.duration(latency), frame=counter)
        else:
            msg = self._BodyEstimate(
                header=m.header(stamp_ns, self.p.tracker_frame), model=self.model_name,
                betas=np.zeros(0, np.float32), root_orientation=m.quaternion(root_q),
                body_pose=np.zeros(0, np.float32), root_translation=v3, joint_names=[], joint_positions=[],
                valid=False, invalid_reason=reason or "invalid", confidence=0.0, estimator="none",
                latency=m.duration(latency), frame=counter)
        self.pub_estimate.publish(msg)

    def _wanted(self, pub: Any) -> bool:
        """Whether an optional output has subscribers (re-checked every 0.5 s; unknown counts as yes), so
        joint states, teleop targets and markers cost nothing when nobody listens."""
        now = time.monotonic()
        hit = self._listeners.get(id(pub))
        if hit is None or now - hit[0] > SUBSCRIBERS_CHECK_S:
            hit = (now, pub.subscription_count() != 0)
            self._listeners[id(pub)] = hit
        return hit[1]

    def _publish_body(self, out: Any, frame: Any, stamp_ns: int) -> None:
        from empose_ros.urdf import joint_angles_from_pose

        p = self.p
        m = self._msgs
        g = out.joint_orientations.double().numpy()  # (22, 3, 3) world
        x = out.joints.double().numpy()              # (22, 3)
        gp = g[_PARENTS[1:]]
        loc_r = np.concatenate([g[:1], np.einsum("nji,njk->nik", gp, g[1:])], 0)
        loc_t = np.concatenate([x[:1], np.einsum("nji,nj->ni", gp, x[1:] - x[_PARENTS[1:]])], 0)
        sel = list(self.teleop_idx)
        tele_r = self.teleop_r @ g[sel]
        q_all = _quat_np(np.concatenate([loc_r, tele_r], 0))  # one conversion for TF and teleop
        q_loc, q_tele = q_all[:NUM_JOINTS], q_all[NUM_JOINTS:]
        if self.pub_tf is not None:
            parents, children, trs, rots = [], [], [], []
            if p.publish_tf:
                parents, children, trs, rots = list(self.tf_parents), list(self.tf_children), list(loc_t), list(q_loc)
            if p.publish_urdf:
                parents.append(p.tracker_frame)
                children.append(self.urdf_root_frame)
                trs.append(x[0])
                rots.append(q_loc[0])
            self.pub_tf.publish(m.transforms(stamp_ns, parents, children, trs, rots))
        if self.pub_joints is not None and self._wanted(self.pub_joints):
            angles = joint_angles_from_pose(out.pose).astype(np.float64)
            self.pub_joints.publish(self._JointState(header=m.header(stamp_ns, ""), name=list(self.urdf_joint_names),
                                                     position=angles, velocity=np.zeros(0), effort=np.zeros(0)))
        if self.pub_urdf is not None and stamp_ns - self._urdf_checked_ns >= URDF_CHECK_PERIOD_NS:
            self._urdf_checked_ns = stamp_ns
            self._update_urdf(out.betas.double().numpy())
        if self.pub_teleop:
            t = x[sel] @ self.teleop_r.T + self.teleop_t
            for k, pub in enumerate(self.pub_teleop):
                if self._wanted(pub):
                    pub.publish(m.pose_stamped(stamp_ns, p.teleop_frame, t[k], q_tele[k]))
        if stamp_ns - self._last_viz_ns >= self._viz_period_ns and self._wanted(self.pub_markers):
            self._last_viz_ns = stamp_ns
            self._publish_markers(x, frame, stamp_ns)

    def _marker(self, stamp_ns: int, ns: str, kind: int, points: np.ndarray, scale: tuple[float, float, float],
                color: tuple[float, float, float, float], lifetime_ns: int) -> Any:
        m = self._msgs
        t = m.types
        rgba = t["std_msgs/msg/ColorRGBA"]
        return t["visualization_msgs/msg/Marker"](
            header=m.header(stamp_ns, self.p.tracker_frame), ns=ns, id=0, type=kind, action=0,
            pose=m.pose((0.0, 0.0, 0.0), (0.0, 0.0, 0.0, 1.0)),
            scale=m.Vector3(x=scale[0], y=scale[1], z=scale[2]),
            color=rgba(r=color[0], g=color[1], b=color[2], a=color[3]), lifetime=m.duration(lifetime_ns),
            frame_locked=False, points=[m.point(q) for q in points], colors=[], texture_resource="",
            texture=t["sensor_msgs/msg/CompressedImage"](header=m.header(0, ""), format="",
                                                         data=np.zeros(0, np.uint8)),
            uv_coordinates=[], text="", mesh_resource="",
            mesh_file=t["visualization_msgs/msg/MeshFile"](filename="", data=np.zeros(0, np.uint8)),
            mesh_use_embedded_materials=False)

    def _publish_markers(self, joints: np.ndarray, frame: Any, stamp_ns: int) -> None:
        life = int(3 * NS_PER_S / self.p.viz_rate) if self.p.viz_rate > 0 else int(0.25 * NS_PER_S)
        seg = np.stack([joints[_PARENTS[1:]], joints[1:]], axis=1).reshape(-1, 3)
        markers = [self._marker(stamp_ns, "empose_skeleton", MARKER_LINE_LIST, seg, (0.02, 0.0, 0.0),
                                (0.2, 0.6, 1.0, 1.0), life),
                   self._marker(stamp_ns, "empose_joints", MARKER_SPHERE_LIST, joints, (0.04, 0.04, 0.04),
                                (0.1, 0.3, 0.9, 1.0), life)]
        pos = np.asarray(frame.positions, dtype=np.float64)
        mk = np.asarray(frame.mask, dtype=bool) if frame.mask is not None else np.ones(len(pos), bool)
        if pos.ndim == 2 and pos.shape[-1] == 3 and mk.shape == pos.shape[:1] and mk.any() \
                and np.isfinite(pos[mk]).all():
            markers.append(self._marker(stamp_ns, "empose_sensors", MARKER_SPHERE_LIST, pos[mk], (0.05, 0.05, 0.05),
                                        (1.0, 0.5, 0.0, 1.0), life))
        self.pub_markers.publish(self._MarkerArray(markers=markers))

    # -- diagnostics ------------------------------------------------------------------------------------
    def diagnostics_status(self) -> tuple[Any, Any]:
        """The two DiagnosticStatusData (input, estimate) of the current window (and start a new one)."""
        from empose_ros.msgs.convert import DIAG_ERROR, DIAG_OK, DIAG_STALE, DIAG_WARN, DiagnosticStatusData

        w, self._win = self._win, _Window()
        span = (w.last_stamp - w.first_stamp) / NS_PER_S if w.frames > 1 and w.last_stamp and w.first_stamp else 0.0
        rate = (w.frames - 1) / span if span > 0 else 0.0
        stale = self.last_input_wall is None or time.monotonic() - self.last_input_wall > STALE_AFTER_S
        counts = {k: v for k, v in self.log.counts.items() if not k.startswith("invalid:")}
        if stale:
            level, text = DIAG_STALE, "no tracker frames" if self.frames == 0 else "tracker stream stopped"
        elif w.dropped or w.missing or counts:
            level = DIAG_WARN
            bits = []
            if w.dropped:
                bits.append(f"{w.dropped} dropped frames")
            if w.missing:
                bits.append("missing sensors " + ",".join(sorted(w.missing)))
            if counts:
                bits.append("bad input: " + ", ".join(f"{k} x{v}" for k, v in sorted(counts.items())))
            text = "; ".join(bits)
        else:
            level, text = DIAG_OK, "ok"
        inp = DiagnosticStatusData(level, f"{ESTIMATOR_NODE_NAME}: input", text, self.p.input_topic, tuple(
            [("rate_hz", f"{rate:.2f}"), ("frames", str(self.frames)), ("frames_in_window", str(w.frames)),
             ("dropped_frames", str(self.dropped_frames)), ("dropped_in_window", str(w.dropped)),
             ("missing_sensors", ",".join(f"{k}:{v}" for k, v in sorted(w.missing.items())) or "none")]
            + [(f"count_{k}", str(v)) for k, v in sorted(counts.items())]))
        frac = w.valid / w.frames if w.frames else 0.0
        proc = np.array(w.proc_s) * 1e3 if w.proc_s else np.zeros(1)
        lat = np.array(w.latency_s) * 1e3 if w.latency_s else np.zeros(1)
        if w.frames == 0:
            level2, text2 = (DIAG_STALE, "no frames")
        elif frac < 0.5:
            level2, text2 = DIAG_ERROR, f"only {100 * frac:.0f} % valid estimates"
        elif frac < 1.0:
            level2, text2 = DIAG_WARN, f"{100 * frac:.0f} % valid estimates"
        else:
            level2, text2 = DIAG_OK, "ok"
        est = DiagnosticStatusData(level2, f"{ESTIMATOR_NODE_NAME}: estimate", text2, str(self.est.model_source),
                                   tuple([("valid_fraction", f"{frac:.3f}"), ("valid_frames", str(self.valid_frames)),
                                          ("mean_confidence", f"{w.conf / w.valid:.3f}" if w.valid else "0"),
                                          ("processing_ms_mean", f"{proc.mean():.3f}"),
                                          ("processing_ms_p99", f"{np.percentile(proc, 99):.3f}"),
                                          ("latency_ms_mean", f"{lat.mean():.3f}"),
                                          ("latency_ms_max", f"{lat.max():.3f}")]
                                         + [(f"invalid_{k}", str(v)) for k, v in sorted(w.reasons.items())]))
        return inp, est

    def _diagnostics(self) -> None:
        from empose_ros.msgs.convert import DiagnosticArrayData, diagnostic_array_msg

        stamp = self.rt.clock.now_ns()
        statuses = self.diagnostics_status()
        if stamp > 0:
            self.pub_diag.publish(diagnostic_array_msg(DiagnosticArrayData(stamp, statuses)))

    def close(self) -> None:
        """Stop the diagnostics timer."""
        if self.pub_diag is not None:
            self.diag_timer.cancel()


def main(args: list[str] | None = None) -> int:
    """``ros2 run empose_ros estimator`` (rclpy)."""
    from empose_ros.rclpy_runtime import estimator_main

    return estimator_main(args)


__all__ = ["EstimatorNode", "SMPL_TO_REP103_QUATERNION", "SMPL_TO_REP103_ROTATION", "TELEOP_JOINTS", "main",
           "make_estimator"]
