rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data:
    scenario: changsha_pass_20210325
    seed: '1'
    synthetic: 'true'
  duration:
    nanoseconds: 517000000000
  files:
  - duration:
      nanoseconds: 517000000000
    message_count: 4144
    path: changsha_pass_20210325.mcap
    starting_time:
      nanoseconds_since_epoch: 1616641485000000000
  message_count: 4144
  relative_file_paths:
  - changsha_pass_20210325.mcap
  ros_distro: jazzy
  starting_time:
    nanoseconds_since_epoch: 1616641485000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 518
    topic_metadata:
      name: /clock
      offered_qos_profiles: []
      serialization_format: cdr
      type: rosgraph_msgs/msg/Clock
      type_description_hash: RIHS01_692f7a66e93a3c83e71765d033b60349ba68023a8c689a79e48078bcb5c58564
  - message_count: 518
    topic_metadata:
      name: /ipss/raw
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/BatteryState
      type_description_hash: RIHS01_4bee5dfce981c98faa6828b868307a0a73f992ed0789f374ee96c8f840e69741
  - message_count: 518
    topic_metadata:
      name: /magnetometer
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/MagneticField
      type_description_hash: RIHS01_e80f32f56a20486c9923008fc1a1db07bbb273cbbf6a5b3bfa00835ee00e4dff
  - message_count: 518
    topic_metadata:
      name: /gnss/odom
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 518
    topic_metadata:
      name: /magnetorquer/dipole
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/Vector3Stamped
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
  - message_count: 518
    topic_metadata:
      name: /truth/sun_vector
      offered_qos_profiles: []
      serialization_format: cdr
      type: geometry_msgs/msg/Vector3Stamped
      type_description_hash: RIHS01_d4829622288cbb443886e7ea94ea5671a3b1be6bab4ad04224432a65f7d7887a
  - message_count: 518
    topic_metadata:
      name: /truth/attitude
      offered_qos_profiles: []
      serialization_format: cdr
      type: nav_msgs/msg/Odometry
      type_description_hash: RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0
  - message_count: 518
    topic_metadata:
      name: /truth/illuminance
      offered_qos_profiles: []
      serialization_format: cdr
      type: sensor_msgs/msg/Illuminance
      type_description_hash: RIHS01_b954b25f452fcf81a91c9c2a7e3b3fd85c4c873d452aecb3cfd8fd1da732a22d
  version: 9
