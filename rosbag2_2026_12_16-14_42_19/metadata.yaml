rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 30207
  starting_time:
    nanoseconds_since_epoch: 1797432139297700090
  message_count: 3
  topics_with_message_count:
    - topic_metadata:
        name: /rosout
        type: rcl_interfaces/msg/Log
        serialization_format: cdr
        offered_qos_profiles:
          - history: unknown
            depth: 0
            reliability: reliable
            durability: transient_local
            deadline:
              sec: 9223372036
              nsec: 854775807
            lifespan:
              sec: 10
              nsec: 0
            liveliness: automatic
            liveliness_lease_duration:
              sec: 9223372036
              nsec: 854775807
            avoid_ros_namespace_conventions: false
        type_description_hash: RIHS01_e28ce254ca8abc06abf92773b74602cdbf116ed34fbaf294fb9f81da9f318eac
      message_count: 3
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
    - rosbag2_2026_12_16-14_42_19_0.mcap
  files:
    - path: rosbag2_2026_12_16-14_42_19_0.mcap
      starting_time:
        nanoseconds_since_epoch: 1797432139297700090
      duration:
        nanoseconds: 30207
      message_count: 3
  custom_data: null
  ros_distro: jazzy
