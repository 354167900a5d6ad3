# One full-body estimate (SMPL-family body-model parameters and joint positions) from empose.
#
# Published by the empose estimator node once per tracker frame.
# Units: metres, radians, seconds (REP-103). Quaternions are (x, y, z, w).
# Joint rotations are SMPL axis-angle vectors (unit axis times angle, radians), each relative to
# its parent joint, in the body model's own (SMPL: y up, body faces +z, +x = subject's left) axes.
# If valid is false, no other parameter field may be used: they hold the rejected estimate, or
# are empty (arrays) and NaN (root_orientation, root_translation), never a zero/identity placeholder.

# stamp: capture stamp of the TrackerArray this estimate was computed from (not the publish time).
# frame_id: the frame that root_orientation, root_translation and joint_positions are expressed in.
std_msgs/Header header

# Body model name, e.g. 'smplh' (what betas and body_pose refer to).
string model

# Shape coefficients of the body model (typically 10); empty = mean shape.
float32[] betas

# SMPL global orientation: rotation of the root (pelvis) joint frame relative to header.frame_id,
# (x, y, z, w).
geometry_msgs/Quaternion root_orientation

# Body joint rotations: 21 joints x 3 axis-angle components = 63 values, radians, SMPL joint
# order 1..21 (left_hip, right_hip, spine1, ..., left_wrist, right_wrist), joint-major
# (body_pose[3*(j-1) : 3*j] is joint j).
float32[] body_pose

# SMPL translation ('trans'), metres, in header.frame_id: the pelvis is at
# J_pelvis(betas) + root_translation for any root orientation.
geometry_msgs/Vector3 root_translation

# Names of the joints in joint_positions (same length and order).
string[] joint_names

# Posed joint positions, metres, in header.frame_id.
geometry_msgs/Point[] joint_positions

# true = usable estimate; false = see invalid_reason.
bool valid

# Why the estimate is not valid (e.g. '3 of 6 sensors invalid'); empty when valid is true.
string invalid_reason

# Estimator's confidence in [0, 1] (1 = all inputs valid and in distribution).
float32 confidence

# Which path produced the estimate, e.g. 'lgd_rnn', 'two_stage'.
string estimator

# Time from header.stamp (capture) to publishing this message.
builtin_interfaces/Duration latency

# Frame counter of the TrackerArray this estimate was computed from.
uint64 frame
