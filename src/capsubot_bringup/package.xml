<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>capsubot_bringup</name>
  <version>0.1.0</version>
  <description>Bring-up of the capsubot suite: parameter files, launch files and the capsubot command line.</description>
  <maintainer email="capsubot@example.org">capsubot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>capsubot_common</exec_depend>
  <exec_depend>capsubot_msgs</exec_depend>
  <exec_depend>capsubot_sim</exec_depend>
  <exec_depend>capsubot_driver</exec_depend>
  <exec_depend>capsubot_controller</exec_depend>
  <exec_depend>capsubot_bag</exec_depend>
  <exec_depend>capsubot_calibration</exec_depend>
  <exec_depend>capsubot_tracker</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>python3-psutil</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
