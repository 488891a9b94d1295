rosbag2_bagfile_information:
  compression_format: ''
  compression_mode: ''
  custom_data: null
  duration:
    nanoseconds: 1324137000000
  files:
  - duration:
      nanoseconds: 1324137000000
    message_count: 6625
    path: r07_bes_bel_relaxed.mcap
    starting_time:
      nanoseconds_since_epoch: 1772395200000000000
  message_count: 6625
  relative_file_paths:
  - r07_bes_bel_relaxed.mcap
  ros_distro: rosbags
  starting_time:
    nanoseconds_since_epoch: 1772395200000000000
  storage_identifier: mcap
  topics_with_message_count:
  - message_count: 1
    topic_metadata:
      name: /run/info
      offered_qos_profiles: []
      serialization_format: cdr
      type: train_advisory_msgs/msg/RunInfo
      type_description_hash: 
        RIHS01_25d2d936ee640479d28586ff26251782c9e78b2f489af861da582dd0fe3e5460
  - message_count: 1
    topic_metadata:
      name: /wind/forecast
      offered_qos_profiles: []
      serialization_format: cdr
      type: train_advisory_msgs/msg/WindProfile
      type_description_hash: 
        RIHS01_f7b234ef04272be82e180b3b2eb55b6d5b90230803c4ce51e0ba2c211bfcd122
  - message_count: 1325
    topic_metadata:
      name: /train/energy
      offered_qos_profiles: []
      serialization_format: cdr
      type: train_advisory_msgs/msg/EnergyMeter
      type_description_hash: 
        RIHS01_1527328c8642843bd2bf2e109f3a8c7b36d0a63a8c71ad0bdb53d8c556ed4c60
  - message_count: 5298
    topic_metadata:
      name: /train/state
      offered_qos_profiles: []
      serialization_format: cdr
      type: train_advisory_msgs/msg/TrainState
      type_description_hash: 
        RIHS01_0282703da59ae10be3e91aca3c7609cfeeaa628fba43875f125e1ef6cf46608e
  version: 9
