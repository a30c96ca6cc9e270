<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>capsubot_common</name>
  <version>0.1.0</version>
  <description>The one node contract of capsubot: parameter spec tables (declaration, validation, --help, docs), the topics table with its QoS profiles, run_node (signals, parameter errors, orderly shutdown, teardown) and the guarded lifecycle node.</description>
  <maintainer email="capsubot@example.org">capsubot developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-yaml</exec_depend>
  <!-- node_main, ros_parameters, ros_topics, lifecycle; delivery builds an rclpy Duration.
       The pure modules (parameters, topics, names, node_args, signals) import none of them. -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <!-- ros_lockstep: the LockstepProgress message. -->
  <exec_depend>capsubot_msgs</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
