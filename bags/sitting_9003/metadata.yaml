rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 20983333733
  starting_time:
    nanoseconds_since_epoch: 1700000000000000000
  message_count: 2402
  topics_with_message_count:
  - topic_metadata:
      name: /trackers
      type: empose_msgs/msg/TrackerArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_87abb5c3dcce6be40d22f96d028b44d8757011355efc1188b7d0b41c01304255
    message_count: 1200
  - topic_metadata:
      name: /ground_truth/body
      type: empose_msgs/msg/BodyEstimate
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_fa887b00f830ec8f49ed81ba20951412e362b4585f34ca77274b88d0368131b7
    message_count: 1200
  - topic_metadata:
      name: /ground_truth/action
      type: std_msgs/msg/String
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: automatic
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18
    message_count: 2
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - sitting_9003_0.mcap
  files:
  - path: sitting_9003_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1700000000000000000
    duration:
      nanoseconds: 20983333733
    message_count: 2402
  custom_data:
    empose.subject: '9003'
    empose.source: 'empose bag simulate: subject 9003, seed 0, noise paper, 60 Hz, actions sitting,calibration'
  ros_distro: jazzy
