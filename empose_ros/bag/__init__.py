"""rosbag2 bags of empose without ROS: writing (MCAP), reading (MCAP and sqlite3), recording over DDS,
recovery after a crash, offline evaluation of the estimator on a bag, and synthetic sample bags.

Modules (see ``docs/bags.md``):

* :mod:`~empose_ros.bag.rosbag2` - the rosbag2 conventions: ``metadata.yaml`` version 9, offered QoS
  profiles, message definitions, type hashes, the empose topics;
* :mod:`~empose_ros.bag.writer` - :class:`~empose_ros.bag.writer.BagWriter`, a rosbag2 MCAP bag writer
  (a bag directory with ``metadata.yaml`` and ``<name>_0.mcap``; chunks reach the disk as they close);
* :mod:`~empose_ros.bag.reader` - opening third-party bags with rosbags' ``AnyReader``, finding the
  tracker and ground-truth topics, checking their definitions, clear one-line errors;
* :mod:`~empose_ros.bag.cdr` - fast CDR decoding of ``TrackerArray`` / ``BodyEstimate`` and batched
  encoding of the estimator outputs (byte-identical to rosbags);
* :mod:`~empose_ros.bag.outputs` - every estimator-node output topic for a whole recording at once;
* :mod:`~empose_ros.bag.evaluate` - ``empose bag-eval``;
* :mod:`~empose_ros.bag.record` - ``empose record`` (Cyclone DDS -> bag);
* :mod:`~empose_ros.bag.recover` - ``empose bag recover`` (a bag whose recorder was killed);
* :mod:`~empose_ros.bag.sample` - synthetic bags with ground truth (``empose bag simulate``, ``bags/``).

Nothing here imports rclpy; ``empose_core`` never imports this package.
"""
