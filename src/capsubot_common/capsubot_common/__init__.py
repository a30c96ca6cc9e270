"""The one node contract of capsubot, shared by every node and tool.

Pure (no rclpy import): names (the suite's ROS names), parameters (the spec tables),
topics (the topics table and its QoS profiles), node_args (what the command line gives a
node), signals (stop requests, teardown limit), history. Their rclpy side: node_main
(run_node), ros_parameters, ros_topics, lifecycle (GuardedLifecycleNode), delivery.
"""
