rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  relative_file_paths:
  - r13_bel_bes_sporty.mcap
  duration:
    nanoseconds: 1086022000000
  starting_time:
    nanoseconds_since_epoch: 1772438400000000000
  message_count: 5435
  topics_with_message_count:
  - topic_metadata:
      name: /run/info
      type: train_advisory_msgs/msg/RunInfo
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_25d2d936ee640479d28586ff26251782c9e78b2f489af861da582dd0fe3e5460
    message_count: 1
  - topic_metadata:
      name: /wind/forecast
      type: train_advisory_msgs/msg/WindProfile
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1
        reliability: reliable
        durability: transient_local
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_f7b234ef04272be82e180b3b2eb55b6d5b90230803c4ce51e0ba2c211bfcd122
    message_count: 1
  - topic_metadata:
      name: /train/state
      type: train_advisory_msgs/msg/TrainState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_0282703da59ae10be3e91aca3c7609cfeeaa628fba43875f125e1ef6cf46608e
    message_count: 4346
  - topic_metadata:
      name: /train/energy
      type: train_advisory_msgs/msg/EnergyMeter
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 10
        reliability: reliable
        durability: volatile
        deadline:
          sec: 0
          nsec: 0
        lifespan:
          sec: 0
          nsec: 0
        liveliness: automatic
        liveliness_lease_duration:
          sec: 0
          nsec: 0
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_1527328c8642843bd2bf2e109f3a8c7b36d0a63a8c71ad0bdb53d8c556ed4c60
    message_count: 1087
  compression_format: ''
  compression_mode: ''
  files:
  - path: r13_bel_bes_sporty.mcap
    starting_time:
      nanoseconds_since_epoch: 1772438400000000000
    duration:
      nanoseconds: 1086022000000
    message_count: 5435
  custom_data:
    train_advisory.recording: complete
  ros_distro: jazzy
