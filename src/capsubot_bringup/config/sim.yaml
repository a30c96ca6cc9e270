# Parameters of sim_node (package capsubot_sim): the programmable supply and
# the capsule robot on its rail, standing in for the hardware.
#   sim_node --ros-args --params-file <share>/capsubot_bringup/config/sim.yaml
# SI units throughout. Write floating-point values with a decimal point (ROS
# parameters are typed: 10 is an integer, 10.0 a double). Ranges are enforced;
# "runtime" parameters may be changed while the node runs (ros2 param set),
# the others are read-only after start.
/**/sim_node:  # in any namespace (a plain "sim_node:" is the root namespace's only)
  ros__parameters:
    # --- model ---
    # A model file (YAML with a model: mapping, SI units, as `capsubot identify
    # --out` writes), or "" for the paper's Table 1 with the ideal solenoid
    # (read-only). The parameters model.M (kg), model.m (kg), model.c (N/m),
    # model.F0 (N), model.mu, model.g (m/s^2), model.nominal_voltage (V, the
    # voltage that gives F0), model.coil_time_constant (s),
    # model.force_exponent and model.force_gradient (1/m) take their defaults
    # from it; give one explicitly (here, --params or -p) to override the file.
    # They are runtime parameters: an environment change applies from the next
    # integration step. Not listed here so that a model_file is not overridden.
    model_file: ""

    # --- the simulated supply ---
    max_voltage: 20.0         # highest output (V); schedules above it are rejected (runtime)
    voltage_tolerance: 0.001  # programming resolution (V): within it of 0 V or max_voltage is output at the limit
    step: 0.001               # list sample duration (s); schedules must use it (read-only)

    # --- outputs, on fixed grids of simulated time (read-only) ---
    state_rate: 1000.0        # /capsubot/state (Hz)
    tracking_rate: 240.0      # /capsubot/tracking, the camera (Hz)
    frame_id: rail            # frame_id of both headers
    # tracking noise (runtime): Gaussian, per marker and frame, standard deviation (m)
    tracking_noise: 0.0
    seed: 0                   # seed of the noise generator (read-only)
    housing_marker_offset: 0.0  # housing marker minus x (m)
    core_marker_offset: 0.0     # core marker minus (x + xi) (m)

    # --- time ---
    # false: real time on the wall clock (ROS system time). true: simulated
    # time from 0 published on /clock, for nodes run with use_sim_time.
    publish_clock: false
    real_time_factor: 1.0     # with publish_clock: simulated s per wall s; 0 = as fast as possible (runtime)
    pacing: wall              # with publish_clock: wall, or lockstep (the clock waits for its participants)
    lockstep_participants: [] # with lockstep: fully qualified nodes waited for from the start
    chunk_duration: 0.005     # longest simulated time between callbacks (s); as fast as possible runs use exactly this
    end_time: 0.0             # with publish_clock: pause at this simulated time (s); 0 = never (runtime)
    start_paused: false       # with publish_clock: start paused, resume with ~/pause false

    # --- initial state, also where ~/reset puts the robot (runtime: applies at the next reset) ---
    x0: 0.0                   # housing position (m)
    x_dot0: 0.0               # housing velocity (m/s)
    xi0: 0.0                  # core offset from the unstrained spring (m)
    xi_dot0: 0.0              # core rate (m/s)
