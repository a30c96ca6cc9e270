"""Stand-ins for ROS users and tools: a client node, an echo node, a /cmd_vel script, a driver session,
and the real ROS 2 command-line tools."""
