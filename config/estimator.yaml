# Parameters of the empose estimator node (ros2 run empose_ros estimator --ros-args --params-file
# config/estimator.yaml -p model:=<checkpoint>, or empose node estimator --params-file config/estimator.yaml).
# Generated from empose_ros/params.py (the single source of names, defaults, ranges and descriptions);
# every parameter is listed with its default. 'model' has no default: pass it on the command line or here.
# Float parameters need a decimal point (viz_rate: 30.0): rclpy refuses an integer for a double parameter.
empose_estimator:
  ros__parameters:
    # ROS time from /clock (bag replay); declared by rclpy itself, read by the DDS runtime too.
    use_sim_time: false
    # Checkpoint: a directory, an 'empose train' run directory, or a shipped checkpoint name (required).
    model: ''
    # The subject's EM-POSE <subject>_offsets.npz ('' = sensors on the skin).
    calibration: ''
    # A two-stage denoiser checkpoint (e.g. two_stage_12) run alongside the model, used while one of the model's sensors is missing ('' = off).
    fallback_model: ''
    # How the denoiser is used: 'fill' (its virtual sensors stand in for the missing ones in the model's fit; better on the test set, docs/two-stage.md) or 'replace' (its estimate takes over, cross-faded).
    fallback_mode: fill
    # Weight of a filled-in sensor in the model's fit (a measured one has 1; fallback_mode 'fill').
    fallback_fill_weight: 0.5
    # Sensor order of incoming frames ('12', '6' or names); '' = the names carried by each TrackerArray.
    sensors: ''
    # Torch device of the model ('cpu', 'cuda', 'cuda:1').
    device: cpu
    # Torch intra-op threads used for one frame.
    threads: 1
    # torch.compile the per-frame path at start-up (about 1 min; roughly halves the latency; falls back to eager when no compiler is available).
    compile: false
    # Weight format of the per-frame path: 'float32' (as trained) or 'int8' (weight-only int8 LSTM and LGD matrices, CPU only: faster at batch 1; LGD RNN joints differ from float32 by under 1 mm on average; docs/streaming.md).
    weights: float32
    # A NaN or non-unit-quaternion reading marked valid drops that sensor ('sensor') or the whole frame ('frame').
    bad_reading: sensor
    # A gap in the stream longer than this (s) resets the estimator.
    reset_gap_s: 0.5
    # Seconds of free shape estimation before the shape is frozen.
    shape_warmup_s: 2.0
    # Frames of the cross-fade when sensors drop out or come back.
    transition_frames: 4
    # A stamp this many seconds before the previous one (a bag loop) resets the estimator instead of being rejected.
    reset_on_backwards_s: 1.0
    # Skip frames older than this on arrival (ROS clock minus stamp, s) to catch up after a stall, publishing them as invalid ('stale_input'); 0 = process every frame.
    max_input_age_s: 0.0
    # TrackerArray input topic.
    input_topic: trackers
    # History depth of the TrackerArray subscription.
    input_qos_depth: 5
    # Reliability of the TrackerArray subscription (best_effort = the sensor-data profile).
    input_qos_reliability: best_effort
    # History depth of the estimate, joint-state, teleop and marker publishers.
    output_qos_depth: 10
    # Reliability of those publishers.
    output_qos_reliability: reliable
    # empose_msgs/BodyEstimate output topic.
    estimate_topic: body_estimate
    # Frame of the incoming poses and of every body output (SMPL axes: y up).
    tracker_frame: em_source_smpl
    # The EM source frame in REP-103 axes (x forward, y left, z up); parent of tracker_frame.
    em_source_frame: em_source
    # Publish the fixed SMPL y-up -> REP-103 z-up rotation em_source_frame -> tracker_frame on /tf_static.
    publish_alignment: true
    # If set, also publish world_frame -> em_source_frame on /tf_static (leave empty when another node, e.g. static_transform_publisher, does).
    world_frame: ''
    # Pose of em_source_frame in world_frame: 'x y z qx qy qz qw' (metres, quaternion (x, y, z, w)).
    world_to_em_source: 0 0 0 0 0 0 1
    # Publish every body joint on /tf (one TFMessage per frame) under tf_prefix.
    publish_tf: true
    # Prefix of the direct TF joint frames (e.g. 'empose/left_wrist').
    tf_prefix: empose/
    # Publish the URDF human on urdf_topic, its joint states, and the TF of its root link (urdf_frame_prefix + 'pelvis').
    publish_urdf: true
    # std_msgs/String topic of the URDF (transient local).
    urdf_topic: robot_description
    # sensor_msgs/JointState topic (3 revolute joints per SMPL joint).
    joint_states_topic: joint_states
    # Frame prefix of the URDF links; give robot_state_publisher the same frame_prefix. Must differ from tf_prefix.
    urdf_frame_prefix: empose_urdf/
    # Republish the URDF when a link offset of the current shape differs by more than this (m).
    urdf_update_tolerance: 0.005
    # Publish geometry_msgs/PoseStamped targets of the wrists and the head (valid frames only).
    publish_teleop: true
    # Teleop target topics: <prefix>left_wrist, <prefix>right_wrist, <prefix>head.
    teleop_topic_prefix: teleop/
    # Frame of the teleop targets: tracker_frame, em_source_frame, or any frame whose pose of em_source_frame is teleop_transform.
    teleop_frame: em_source
    # Pose of em_source_frame in teleop_frame 'x y z qx qy qz qw' (used when teleop_frame is neither tracker_frame nor em_source_frame).
    teleop_transform: 0 0 0 0 0 0 1
    # visualization_msgs/MarkerArray of the skeleton and the sensors.
    markers_topic: body_markers
    # Rate of the MarkerArray in Hz (0 = every frame).
    viz_rate: 30.0
    # Period of /diagnostics in seconds (0 = off).
    diagnostics_period: 1.0
