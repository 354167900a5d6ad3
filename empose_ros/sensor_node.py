"""The sensor node: publishes EM tracker frames as ``empose_msgs/TrackerArray`` at the data rate.

Sources (parameter ``source``, :class:`~empose_ros.params.SensorParams`):

* ``simulator`` - :class:`~empose_ros.drivers.simulator.SimulatorDriver` (procedural motion, virtual
  sensors, EM noise), at ``rate`` Hz (0 = 120 Hz, up to 240 Hz);
* ``file`` - :class:`~empose_ros.drivers.playback.PlaybackDriver` (an EM-POSE ``*_clean.npz`` or a folder);
* ``driver`` - a hardware plug-in (:class:`~empose_ros.drivers.base.TrackerDriver`, ``driver:=pkg.mod:Class``).

Outputs:

=====================  ===========================  ==================================================
topic (default)        type                         content
=====================  ===========================  ==================================================
``trackers``           empose_msgs/TrackerArray     every frame: capture stamp (ROS clock at reading,
                                                    or the driver's), frame counter, names, poses in
                                                    ``frame_id`` (SMPL axes), valid flags; invalid
                                                    sensors carry NaN poses (message convention)
``trackers/poses``     geometry_msgs/PoseArray      the valid sensors, at ``viz_rate`` (RViz)
``/diagnostics``       diagnostic_msgs/Diagnostic-  rate, frames, valid-sensor fraction, source
                       Array
=====================  ===========================  ==================================================

Under ``use_sim_time`` frames are stamped with the sim clock; nothing is published before the first
``/clock`` (stamp 0). Stamps never repeat: a clock that did not advance gives ``previous + 1 ns``.
"""
from __future__ import annotations

from typing import Any

import numpy as np

from empose_core.errors import EmposeError, InputError
from empose_ros import qos
from empose_ros.drivers.base import DriverFrame, DriverInfo, EndOfStream, TrackerDriver, load_driver
from empose_ros.params import SENSOR_NODE_NAME, SensorParams
from empose_ros.runtime import NS_PER_S, Runtime, messages

TRACKER_ARRAY = "empose_msgs/msg/TrackerArray"
POSE_ARRAY = "geometry_msgs/msg/PoseArray"
DIAGNOSTIC_ARRAY = "diagnostic_msgs/msg/DiagnosticArray"
MAX_DRAIN = 64  # frames taken from an unpaced driver per tick
QUATERNION_TOL = 1e-3  # | |q| - 1 | allowed for a valid sensor (as the message layer)


def make_driver(p: SensorParams) -> TrackerDriver:
    """The driver the parameters ask for (not opened yet).

    Raises:
        InputError: bad driver settings (unknown action, noise profile, sensor, plug-in).
    """
    if p.source == "simulator":
        from empose_ros.drivers.simulator import SimulatorDriver

        return SimulatorDriver(sensors=p.sensors, rate=p.rate, actions=p.sim_actions, clip_s=p.sim_clip_s,
                               seed=p.sim_seed, noise=p.sim_noise, offsets=p.sim_offsets, loop=p.loop)
    if p.source == "file":
        from empose_ros.drivers.playback import PlaybackDriver

        return PlaybackDriver(p.file_path, sensors=p.sensors, rate=p.rate, file_fps=p.file_fps, loop=p.loop)
    config: dict[str, Any] = {}
    if p.driver_config.strip():
        import yaml

        try:
            config = yaml.safe_load(p.driver_config) or {}
        except yaml.YAMLError as exc:
            raise InputError(f"parameter 'driver_config': not valid YAML ({exc})") from None
        if not isinstance(config, dict):
            raise InputError(f"parameter 'driver_config': {p.driver_config!r} is not a YAML mapping")
    return load_driver(p.driver, config)


class SensorNode:
    """Tracker publisher (module docstring).

    Args:
        runtime: the :class:`~empose_ros.runtime.Runtime` (rclpy, DDS or in memory).
        driver: use this driver instead of the one the parameters name (tests, embedding).

    Raises:
        EmposeError: bad parameters or a driver that cannot open (the message names the parameter/file).
    """

    def __init__(self, runtime: Runtime, driver: TrackerDriver | None = None) -> None:
        from empose_core.sensors import canonical_sensor_name

        self.rt = runtime
        self.log = runtime.logger
        self.p: SensorParams = runtime.parameters(SensorParams)
        self.driver = driver if driver is not None else make_driver(self.p)
        try:
            self.info: DriverInfo = self.driver.open()
        except BaseException:
            self.driver.close()
            raise
        try:
            self.names = tuple(canonical_sensor_name(n, what="driver sensor name") for n in self.info.names)
        except EmposeError:
            self.driver.close()
            raise
        self.rate = self.p.rate if (self.p.rate and not self.info.paced) else self.info.rate_hz
        if self.p.rate and self.info.paced and abs(self.p.rate - self.info.rate_hz) > 1e-6:
            self.log.warning(f"rate {self.p.rate:g} Hz requested, the driver runs at {self.info.rate_hz:g} Hz")
        self.frame_count = 0
        self.last_stamp_ns = 0
        self.finished = False
        self._viz_period_ns = int(NS_PER_S / self.p.viz_rate) if self.p.viz_rate > 0 else 0
        self._last_viz_ns = -(10 ** 18)
        self._window: list[int] = []  # stamps of the current diagnostics window
        self._window_valid = 0.0
        self._msgs = messages()
        self._TrackerArray = self._msgs.types[TRACKER_ARRAY]
        self._PoseArray = self._msgs.types[POSE_ARRAY]

        out = qos.publisher_qos(self.p.qos_depth, self.p.qos_reliability)
        self.pub_trackers = runtime.create_publisher(self.p.topic, TRACKER_ARRAY, out)
        self.pub_poses = (runtime.create_publisher(self.p.pose_array_topic, POSE_ARRAY, qos.DEFAULT)
                          if self.p.publish_pose_array else None)
        self.pub_diag = (runtime.create_publisher("/diagnostics", DIAGNOSTIC_ARRAY, qos.DEFAULT)
                         if self.p.diagnostics_period > 0 else None)
        poll = self.rate if self.info.paced else min(2.0 * self.rate, 2000.0)
        self.timer = runtime.create_timer(1.0 / poll, self._tick)
        if self.pub_diag is not None:
            self.diag_timer = runtime.create_timer(self.p.diagnostics_period, self._diagnostics)
        self.log.info(f"{SENSOR_NODE_NAME}: {self.info.description}; publishing {len(self.names)} sensors on "
                      f"{self.pub_trackers.topic} ({out.describe()}) in frame '{self.p.frame_id}' at "
                      f"{self.rate:g} Hz")

    # -- per frame --------------------------------------------------------------------------------------
    def _tick(self) -> None:
        if self.finished:
            return
        for _ in range(1 if self.info.paced else MAX_DRAIN):
            try:
                frame = self.driver.read_frame()
            except EndOfStream as exc:
                self.finished = True
                self.log.info(f"end of the tracker stream after {self.frame_count} frames ({exc})")
                return
            except EmposeError as exc:
                self.log.once("driver_error", f"driver read failed: {exc}", "error")
                return
            if frame is None:
                return
            self.publish_frame(frame)

    def _stamp(self, frame: DriverFrame) -> int | None:
        now = self.rt.clock.now_ns() if frame.stamp_ns is None else int(frame.stamp_ns)
        if now <= 0:
            self.log.once("no_clock", "no time yet (use_sim_time without /clock?): frames are not published",
                          "warning")
            return None
        if now <= self.last_stamp_ns:
            now = self.last_stamp_ns + 1
        return now

    def publish_frame(self, frame: DriverFrame) -> bool:
        """Publish one frame (TrackerArray, and the PoseArray when due). Returns False if it was dropped."""
        stamp = self._stamp(frame)
        if stamp is None:
            return False
        counter = self.frame_count if frame.frame is None else int(frame.frame)
        s = len(self.names)
        try:
            pos = np.asarray(frame.positions, dtype=np.float64).reshape(s, 3)
            quat = np.asarray(frame.quaternions, dtype=np.float64).reshape(s, 4)
            valid = np.asarray(frame.valid, dtype=bool).reshape(s).copy()
            quality = (np.zeros(0, np.float32) if frame.quality is None
                       else np.asarray(frame.quality, dtype=np.float32).reshape(s))
        except (TypeError, ValueError) as exc:
            self.log.once("bad_driver_frame", f"driver frame {counter} dropped: arrays do not fit {s} sensors "
                          f"({exc})", "warning")
            return False
        ok = np.isfinite(pos).all(-1) & np.isfinite(quat).all(-1)
        ok &= np.abs(np.linalg.norm(np.where(ok[:, None], quat, 0.0), axis=-1) - 1.0) <= QUATERNION_TOL
        if (valid & ~ok).any():
            self.log.once("bad_driver_reading", f"driver frame {counter}: NaN pose or non-unit quaternion of a "
                          "valid sensor; published as invalid", "warning")
            valid &= ok
        pos = np.where(valid[:, None], pos, np.nan)  # the message convention for invalid sensors
        quat = np.where(valid[:, None], quat, np.nan)
        m = self._msgs
        fid = self.p.frame_id
        msg = self._TrackerArray(header=m.header(stamp, fid), frame=counter, names=list(self.names),
                                 poses=[m.pose_stamped(stamp, fid, pos[i], quat[i]) for i in range(s)],
                                 valid=valid, quality=quality)
        self.pub_trackers.publish(msg)
        self.frame_count += 1
        self.last_stamp_ns = stamp
        self._window.append(stamp)
        self._window_valid += float(valid.mean()) if s else 0.0
        if self.pub_poses is not None and stamp - self._last_viz_ns >= self._viz_period_ns:
            self._last_viz_ns = stamp
            idx = np.flatnonzero(valid)
            self.pub_poses.publish(self._PoseArray(header=m.header(stamp, fid),
                                                   poses=[m.pose(pos[i], quat[i]) for i in idx]))
        return True

    # -- diagnostics ------------------------------------------------------------------------------------
    def _diagnostics(self) -> None:
        from empose_ros.msgs.convert import (DIAG_ERROR, DIAG_OK, DIAG_WARN, DiagnosticArrayData,
                                             DiagnosticStatusData, diagnostic_array_msg)

        n = len(self._window)
        rate = (n - 1) / ((self._window[-1] - self._window[0]) / NS_PER_S) if n > 1 and \
            self._window[-1] > self._window[0] else 0.0
        valid = self._window_valid / n if n else 0.0
        if self.finished:
            level, msg = DIAG_WARN, "stream ended"
        elif n == 0:
            level, msg = DIAG_ERROR, "no frames published"
        elif rate < 0.8 * self.rate:
            level, msg = DIAG_WARN, f"publishing at {rate:.1f} Hz, expected {self.rate:g} Hz"
        else:
            level, msg = DIAG_OK, "ok"
        values = [("source", self.p.source), ("description", self.info.description),
                  ("rate_hz", f"{rate:.2f}"), ("nominal_rate_hz", f"{self.rate:g}"),
                  ("frames_published", str(self.frame_count)), ("valid_sensor_fraction", f"{valid:.3f}"),
                  ("sensors", ",".join(self.names))]
        values += [(f"count_{k}", str(v)) for k, v in sorted(self.log.counts.items())]
        stamp = self.rt.clock.now_ns()
        self._window = []
        self._window_valid = 0.0
        if stamp <= 0:
            return
        self.pub_diag.publish(diagnostic_array_msg(DiagnosticArrayData(stamp, (DiagnosticStatusData(
            level, f"{SENSOR_NODE_NAME}: trackers", msg, self.p.source, tuple(values)),))))

    def close(self) -> None:
        """Stop the timers and close the driver."""
        self.timer.cancel()
        if self.pub_diag is not None:
            self.diag_timer.cancel()
        self.driver.close()


def main(args: list[str] | None = None) -> int:
    """``ros2 run empose_ros sensor`` (rclpy)."""
    from empose_ros.rclpy_runtime import sensor_main

    return sensor_main(args)
