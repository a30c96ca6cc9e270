# Parameters of camera_sim_node (package capsubot_tracker): a simulated camera
# filming the simulator's robot (capsubot/state) into image_raw, for the camera
# path without a camera (capsubot up --sim-time --camera-sim).
#   camera_sim_node --ros-args --params-file <share>/capsubot_bringup/config/camera_sim.yaml
# SI units; doubles with a decimal point. All are read at start.
/**/camera_sim_node:  # in any namespace
  ros__parameters:
    # --- the image: 0.2 mm per pixel over 128 mm x 48 mm of rail ---
    width: 640                # px
    height: 240               # px
    metres_per_pixel: 0.0002  # m/px
    rail_origin_x: 100.0      # px: image column of rail position 0
    rail_origin_y: 120.0      # px: image row of the rail line
    rail_angle: 0.0           # rad from the image's +x towards +y
    encoding: mono8           # mono8, bgr8, rgb8, yuv422 (UYVY) or yuyv

    # --- the exposure ---
    fps: 240.0                # Hz of the states' clock (simulated time with --sim-time)
    exposure: 0.001           # s: the motion blur (at most 1 / fps)
    blur_samples: 16          # positions averaged over an exposure
    noise: 0.0                # grey levels, standard deviation
    seed: 0                   # frame k's noise from (seed, k)
    lighting_time: 0.0        # s: from then on every grey level times lighting_gain
    lighting_gain: 1.0        # 1.0 = no lighting step
    occluded_marker: ""       # "", housing or core: covered from occlusion_start
    occlusion_start: 0.0      # s
    occlusion_duration: 0.0   # s

    # --- the markers ---
    dictionary: 4X4_50
    housing_id: 0
    core_id: 1
    housing_marker_side: 0.02  # m
    core_marker_side: 0.02     # m
    housing_marker_offset: 0.0   # m: housing marker centre minus x
    core_marker_offset: 0.035    # m: core marker centre minus (x + xi), so the markers never overlap
    frame_id: camera          # frame_id of the image headers
