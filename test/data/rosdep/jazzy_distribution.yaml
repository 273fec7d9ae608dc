# Entries copied verbatim from ros/rosdistro, jazzy/distribution.yaml at commit
# 0006cdad667d515a8328dae16964acbaf8fe1ad7 (BSD-3-Clause, LICENSE.rosdistro.txt): the repositories that release
# the ROS packages package.xml depends on. See SOURCES.md.
release_platforms:
  debian:
  - bookworm
  rhel:
  - '9'
  ubuntu:
  - noble
repositories:
  common_interfaces:
    doc:
      type: git
      url: https://github.com/ros2/common_interfaces.git
      version: jazzy
    release:
      packages:
      - actionlib_msgs
      - common_interfaces
      - diagnostic_msgs
      - geometry_msgs
      - nav_msgs
      - sensor_msgs
      - sensor_msgs_py
      - shape_msgs
      - std_msgs
      - std_srvs
      - stereo_msgs
      - trajectory_msgs
      - visualization_msgs
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/common_interfaces-release.git
      version: 5.3.6-1
    source:
      test_pull_requests: true
      type: git
      url: https://github.com/ros2/common_interfaces.git
      version: jazzy
    status: maintained
  rcl_interfaces:
    doc:
      type: git
      url: https://github.com/ros2/rcl_interfaces.git
      version: jazzy
    release:
      packages:
      - action_msgs
      - builtin_interfaces
      - composition_interfaces
      - lifecycle_msgs
      - rcl_interfaces
      - rosgraph_msgs
      - service_msgs
      - statistics_msgs
      - test_msgs
      - type_description_interfaces
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/rcl_interfaces-release.git
      version: 2.0.3-1
    source:
      test_pull_requests: true
      type: git
      url: https://github.com/ros2/rcl_interfaces.git
      version: jazzy
    status: maintained
  rclpy:
    doc:
      type: git
      url: https://github.com/ros2/rclpy.git
      version: jazzy
    release:
      tags:
        release: release/jazzy/{package}/{version}
      url: https://github.com/ros2-gbp/rclpy-release.git
      version: 7.1.6-1
    source:
      test_pull_requests: true
      type: git
      url: https://github.com/ros2/rclpy.git
      version: jazzy
    status: maintained
