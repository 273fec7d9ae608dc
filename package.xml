<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>tyre_node</name>
  <version>0.1.0</version>
  <description>Serves Magic Formula, brush-model and learned-fusion tyre forces per wheel over ROS 2 topics, records them to MCAP and trains the fusion offline.</description>
  <maintainer email="tyre_node@example.com">tyre_node developers</maintainer>
  <license>BSD-3-Clause</license>

  <!-- ROS 2 Jazzy packages (jazzy/distribution.yaml) -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>

  <!-- Python dependencies under their rosdep keys (rosdep/python.yaml). The ones without a rosdep key
       (torch, safetensors, mcap, mcap-ros2-support, zstandard, lz4, numba, rosbags) come from pip: see the README's
       workspace section. test/test_packaging.py checks both lists. -->
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-pytest-timeout</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-psutil</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
