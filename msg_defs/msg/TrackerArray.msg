# One synchronised frame of electromagnetic (EM) 6-DoF tracker measurements.
#
# Published by the empose sensor node, consumed by the empose estimator node.
# Units: metres, seconds (REP-103). Quaternions are (x, y, z, w), as in every ROS message.
# names, poses and valid always have the same length S (one entry per sensor, same order);
# quality has length S or 0.

# stamp: capture time of the synchronised frame on the ROS clock (sim time under use_sim_time).
# frame_id: the EM source (transmitter) frame that every pose is expressed in.
std_msgs/Header header

# Device frame counter, increasing by one per device frame; a gap means dropped frames.
uint64 frame

# Sensor names, e.g. 'left_lower_arm' (empose_core.sensors.SENSOR_NAMES).
string[] names

# Pose of each sensor in the EM source frame.
# poses[i].header.stamp: capture time of sensor i (may differ from header.stamp by the
#   device's per-sensor sampling offset); poses[i].header.frame_id: equal to header.frame_id.
# The pose of a sensor with valid[i] == false carries no information (empose writes NaN there,
# never a zero/identity placeholder).
geometry_msgs/PoseStamped[] poses

# Per-sensor validity: false = no usable measurement this frame (tracking lost, out of range,
# dropped by the device).
bool[] valid

# Optional per-sensor measurement quality in [0, 1] (1 = best, device specific);
# empty = unknown for all sensors, NaN = unknown for that sensor.
float32[] quality
