<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>capsubot_tracker</name>
  <version>0.1.0</version>
  <description>Camera tracking of the housing and core ArUco markers along the rail (metres), from ROS images, cameras and video files, and a simulated camera that renders them.</description>
  <maintainer email="capsubot@example.org">capsubot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>capsubot_msgs</exec_depend>
  <exec_depend>capsubot_common</exec_depend>
  <exec_depend>capsubot_sim</exec_depend>
  <exec_depend>capsubot_bag</exec_depend>
  <exec_depend>python3-opencv</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>capsubot_sim</test_depend>
  <test_depend>capsubot_controller</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
