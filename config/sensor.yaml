# Parameters of the empose sensor node (ros2 run empose_ros sensor --ros-args --params-file config/sensor.yaml,
# or empose node sensor --params-file config/sensor.yaml). Generated from empose_ros/params.py (the single
# source of names, defaults, ranges and descriptions); every parameter is listed with its default.
# Float parameters need a decimal point (rate: 120.0): rclpy refuses an integer for a double parameter.
empose_sensor:
  ros__parameters:
    # ROS time from /clock (bag replay); declared by rclpy itself, read by the DDS runtime too.
    use_sim_time: false
    # Where tracker frames come from: the live simulator (procedural motion, virtual sensors, EM noise), an EM-POSE file or folder, or a driver plug-in.
    source: simulator
    # Publishing rate in Hz; 0 = the source's own rate (simulator 120 Hz, a file its stored fps or file_fps, a driver its nominal rate). Simulator and files are resampled to it (positions linear, rotations slerp).
    rate: 0.0
    # Sensors to publish: '12', '6' or comma-separated names (empose_core.sensors.SENSOR_NAMES, aliases accepted).
    sensors: '12'
    # Frame of the published poses (header.frame_id): the EM source frame in SMPL axes (y up), as the estimator expects.
    frame_id: em_source_smpl
    # TrackerArray output topic.
    topic: trackers
    # Also publish the valid sensors as geometry_msgs/PoseArray (for RViz).
    publish_pose_array: true
    # PoseArray output topic.
    pose_array_topic: trackers/poses
    # Rate of the PoseArray in Hz (0 = every frame).
    viz_rate: 30.0
    # History depth of the TrackerArray publisher (keep-last).
    qos_depth: 10
    # Reliability of the TrackerArray publisher (reliable matches reliable and best-effort subscribers).
    qos_reliability: reliable
    # Start over at the end of the file list / simulator clip list.
    loop: true
    # source=file: an EM-POSE *_clean.npz sequence or a folder of them (played in name order).
    file_path: ''
    # source=file: frame rate of the files in Hz; 0 = the rate stored in the file, else 30 Hz (the released EM-POSE files store none).
    file_fps: 0.0
    # source=simulator: comma-separated actions played in turn (empose_core.data.motion.ACTION_NAMES).
    sim_actions: 'arms,walking,lunges,jumping_jacks'
    # source=simulator: seconds per generated clip.
    sim_clip_s: 10.0
    # source=simulator: random seed (subject shape, offsets, motion, noise).
    sim_seed: 0
    # source=simulator: EM noise profile (empose_core.sensors.noise profiles: none, paper, default, realistic_dropouts, harsh).
    sim_noise: default
    # source=simulator: strap the sensors with random subject offsets (else on the skin).
    sim_offsets: true
    # source=driver: the plug-in as 'package.module:ClassName' (a TrackerDriver subclass, empose_ros.drivers.base).
    driver: ''
    # source=driver: YAML mapping passed to the driver's constructor as keyword arguments, e.g. '{port: /dev/ttyUSB0}'.
    driver_config: ''
    # Period of /diagnostics in seconds (0 = off).
    diagnostics_period: 1.0
