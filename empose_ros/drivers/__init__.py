"""Tracker sources for the sensor node: the abstract :class:`~empose_ros.drivers.base.TrackerDriver`
plug-in interface, the live simulator (:mod:`.simulator`) and EM-POSE file playback (:mod:`.playback`)."""
from empose_ros.drivers.base import DriverFrame, DriverInfo, EndOfStream, TrackerDriver, load_driver

__all__ = ["DriverFrame", "DriverInfo", "EndOfStream", "TrackerDriver", "load_driver"]
