rosbag2_bagfile_information:
  version: 9
  storage_identifier: mcap
  duration:
    nanoseconds: 277656
  starting_time:
    nanoseconds_since_epoch: 1797551211106350813
  message_count: 2
  topics_with_message_count:
  - topic_metadata:
      name: /wheels/fl/state
      type: sensor_msgs/msg/JointState
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 100
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e
    message_count: 0
  - topic_metadata:
      name: /wheels/fl/force/reference
      type: geometry_msgs/msg/WrenchStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 100
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
    message_count: 0
  - topic_metadata:
      name: /wheels/fl/force/pacejka
      type: geometry_msgs/msg/WrenchStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 100
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
    message_count: 0
  - topic_metadata:
      name: /wheels/fl/force/brush
      type: geometry_msgs/msg/WrenchStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 100
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
    message_count: 0
  - topic_metadata:
      name: /wheels/fl/force/fused
      type: geometry_msgs/msg/WrenchStamped
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 100
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_8dc3deaf06b2ab281f9f9a742a8961c328ca7cec16e3fd6586d3a5c83fa78f77
    message_count: 0
  - topic_metadata:
      name: /diagnostics
      type: diagnostic_msgs/msg/DiagnosticArray
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 100
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_5a8a36efb05fb25070fa0fb3810290c0e6cd4862b54a8fb975a1ee8dc55a333e
    message_count: 1
  - topic_metadata:
      name: /parameter_events
      type: rcl_interfaces/msg/ParameterEvent
      serialization_format: cdr
      offered_qos_profiles:
      - history: keep_last
        depth: 1000
        reliability: reliable
        durability: volatile
        deadline:
          sec: 9223372036
          nsec: 854775807
        lifespan:
          sec: 9223372036
          nsec: 854775807
        liveliness: system_default
        liveliness_lease_duration:
          sec: 9223372036
          nsec: 854775807
        avoid_ros_namespace_conventions: false
      type_description_hash: RIHS01_043e627780fcad87a22d225bc2a037361dba713fca6a6b9f4b869a5aa0393204
    message_count: 1
  compression_format: ''
  compression_mode: ''
  relative_file_paths:
  - tyre_node_0.mcap
  files:
  - path: tyre_node_0.mcap
    starting_time:
      nanoseconds_since_epoch: 1797551211106350813
    duration:
      nanoseconds: 277656
    message_count: 2
  custom_data:
    checkpoint: fusion/default.safetensors
    checkpoint_sha256: 1f75d94967499b2c3a36a2f07b9936a3624dcd078f7725481274b194f303e289
    fusion_method: linear
    node: /tyre_node
    package: tyre_node
    package_version: 0.1.0
    parameters: '{"bad_input.max_abs_angular_speed": 2000.0, "bad_input.max_abs_reference": 1000000.0, "bad_input.max_abs_slip_angle": 1.5707963267948966, "bad_input.max_abs_slip_ratio": 10.0, "bad_input.max_abs_speed": 150.0, "bad_input.max_channels": 64, "bad_input.max_state_bytes": 8192, "bad_input.max_vertical_load": 100000.0, "bad_input.min_road_friction": 0.001, "brush.a": 0.0, "brush.cpx": 0.0, "brush.cpy": 0.0, "brush.mode": "derived", "brush.mu_x": 0.0, "brush.mu_y": 0.0, "defaults.inclination_angle": 0.0, "defaults.longitudinal_speed": 0.0, "defaults.pressure": 0.0, "defaults.road_friction": 1.0, "defaults.turn_slip": 0.0, "diagnostics.log_throttle": 5.0, "diagnostics.period": 0.2, "diagnostics.rmse_window": 1000, "frame_prefix": "a", "fusion.checkpoint": "fusion/default.safetensors", "fusion.linear.w": 0.5, "fusion.method": "linear", "fusion.sigmoid.c": 0.5, "fusion.sigmoid.s": 10.0, "model_dirs": "/tmp/pytest-of-root/pytest-176/test_no_parameter_value_of_any0/models", "pacejka.tir_file": "tyres/PacejkaBook_Defaults.tir", "pacejka.transient": false, "pacejka.use_mode": 111, "qos.depth": 100, "record.compression": "zstd", "record.dir": "a", "record.enabled": true, "record.flush_period": 0.5, "record.max_bytes": 536870912, "record.max_duration": 3600.0, "record.queue_size": 100000, "transient.max_gap": 0.1, "wheels": ["fl"]}'
    tir_name: PacejkaBook_Defaults.tir
    tir_path: /work/wt/harden/config/tyres/PacejkaBook_Defaults.tir
    tir_sha256: 7ead04c26e4bc6c05cd19d39250d0bf1af42506e11acf007f429d96d5bfcea1a
    use_mode: '111'
  ros_distro: jazzy
