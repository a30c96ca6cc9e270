<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>capsubot_bag</name>
  <version>0.1.0</version>
  <description>Recording of every topic to rosbag2 MCAP, replay, and analysis of recordings (paper sect. 7).</description>
  <maintainer email="capsubot@example.org">capsubot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>capsubot_common</exec_depend>
  <exec_depend>capsubot_msgs</exec_depend>
  <exec_depend>capsubot_sim</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <exec_depend>python3-zstandard</exec_depend>
  <!-- LZ4-compressed chunks of MCAP files from other recorders (rosbag2/scanner.py) -->
  <exec_depend>python3-lz4</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-rosbags</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
