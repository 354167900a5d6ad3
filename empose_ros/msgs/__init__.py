"""ROS 2 message layer of empose: the ``empose_msgs`` types, conversions and CDR (no rclpy needed).

``typestore`` loads ``msg_defs/msg/*.msg`` into a rosbags Jazzy typestore, ``convert`` maps plain
dataclasses to/from rosbags messages and (de)serializes CDR, ``dds_types`` (imported on demand, needs
``cyclonedds``) generates the matching Cyclone DDS dataclasses.
"""
