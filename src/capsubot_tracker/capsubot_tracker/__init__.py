"""Marker tracking of the capsule robot on its rail (pure Python, no rclpy).

detection (ArUco markers in pixels) -> geometry (rail axis, scale, metres)
-> pipeline (MarkerTracker: frames in, positions out, health counters);
calibration_files (rail and camera YAML), image_encodings (sensor_msgs/Image
bytes to grayscale), video (files and devices), rendering (a simulated
camera for tests and demos).
"""
