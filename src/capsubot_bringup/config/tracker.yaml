# Parameters of tracker_node (package capsubot_tracker): the housing and core
# markers filmed on the rail, published as capsubot/tracking (m).
#   tracker_node --ros-args --params-file <share>/capsubot_bringup/config/tracker.yaml
# A lab's camera.yaml (capsubot up --tracker camera.yaml, capsubot track --params
# camera.yaml) needs only the lines it changes, under the same section. SI units;
# doubles with a decimal point. All are read at start (docs/tracker.md).
/**/tracker_node:  # in any namespace
  ros__parameters:
    # --- the frames ---
    # "": subscribe to image_raw (a ROS camera driver: usb_cam, v4l2_camera, or
    # camera_sim_node); /dev/video0 (or 0): open that camera through OpenCV;
    # a path: play that video file at its frame rate.
    source: ""
    fps: 0.0                  # Hz: a file's frames at index / fps, a device's rate asked; 0 = their own
    use_camera_info: false    # lens distortion from the first camera_info message (frames wait for it)
    camera_info_file: ""      # or from this camera_info YAML (camera_calibration writes it)

    # --- scale and axis ---
    # A rail calibration YAML (two image points on the rail and the distance
    # between them, m). "": the scale from the markers' printed side, the axis
    # from their motion (fixed after axis_min_travel).
    rail_calibration: ""
    scale_window: 241         # marker sightings in the running median of the marker scale
    axis_min_travel: 0.003    # m along a line before the axis from the motion is fixed
    axis_reversed: false      # axis from the motion: positions grow to the image's left instead

    # --- the markers (print them with a white margin of one cell) ---
    dictionary: 4X4_50
    housing_id: 0
    core_id: 1
    housing_marker_side: 0.02  # m: the black square as printed, measured with calipers
    core_marker_side: 0.02     # m

    # --- detection speed ---
    search_margin: 0.6        # marker sides searched around the last position first; 0 = whole frames

    # --- /diagnostics ---
    # WARN when positions per second fall below samples_per_period /
    # shortest_period (133 /s by default), what the controller's velocity
    # estimate over whole PWM periods needs.
    shortest_period: 0.03     # s: the shortest PWM period driven
    samples_per_period: 4.0
    health_window: 1.0        # s of frame stamps the rates and latencies cover
    diagnostics_period: 1.0   # s between statuses
    frame_id: rail            # frame_id of the tracking header
