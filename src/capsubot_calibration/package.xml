<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>capsubot_calibration</name>
  <version>0.1.0</version>
  <description>Calibration of the capsule robot: sweep experiments, identification of the model from measured velocities, and velocity maps from a model or from measurements (paper sect. 7).</description>
  <maintainer email="capsubot@example.org">capsubot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>capsubot_bag</exec_depend>
  <exec_depend>capsubot_common</exec_depend>
  <exec_depend>capsubot_controller</exec_depend>
  <exec_depend>capsubot_driver</exec_depend>
  <exec_depend>capsubot_msgs</exec_depend>
  <exec_depend>capsubot_sim</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <test_depend>python3-numba</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-rosbags</test_depend>
  <test_depend>python3-yaml</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
