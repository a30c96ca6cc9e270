# Parameters of controller_node (capsubot_controller), SI units.
# Load with: controller_node --ros-args --params-file controller.yaml
/**/controller_node:  # in any namespace (a plain "controller_node:" is the root namespace's only)
  ros__parameters:
    # Velocity map file written by `capsubot map build --out FILE` (from a model,
    # or from measurements with --from-points/--from-bag). Empty: the default
    # map (periods 20..200 ms on the 1 ms step) for the model and amplitude,
    # built on first use (a few seconds for the ideal model, up to a minute
    # with coil lag or a force gradient) into the cache ($CAPSUBOT_CACHE_DIR,
    # else $XDG_CACHE_HOME/capsubot, else ~/.cache/capsubot). A model map built
    # for other model parameters or amplitude is refused; a measured map is
    # checked for its amplitude only. Changing it at run time, or calling
    # ~/reload_map (std_srvs/Trigger), reloads it.
    map_file: ""
    # The robot (read only): a model file (YAML with a model: mapping, SI
    # units, as `capsubot identify --out` writes), or "" for the paper's
    # Table 1 with the ideal solenoid. The parameters model.M (kg), model.m
    # (kg), model.c (N/m), model.F0 (N), model.mu, model.g (m/s^2),
    # model.nominal_voltage (V, the voltage that gives F0),
    # model.coil_time_constant (s), model.force_exponent and
    # model.force_gradient (1/m) take their defaults from it; give one
    # explicitly (--params or -p) to override the file. Not listed here so
    # that a model_file is not overridden.
    model_file: ""
    # nearest: any (T, tau) of the map, the lowest energy per metre among
    # near-equal ones; fixed_period: T where |V| is largest, only the duty
    # varied (paper sect. 8).
    policy: nearest
    # m/s: map points this close to the best match count as equal (energy tie-break).
    tolerance: 0.0001
    # m/s: the current point is kept while its V is within this of the
    # command, so noise on /cmd_vel does not make the choice chatter.
    hysteresis: 0.0002
    # Correct the map's target by the velocity measured from /capsubot/tracking
    # (integral action, along the flank of V(tau) at the fastest period, two
    # neighbouring duties alternated period by period). false: open loop.
    closed_loop: false
    # 1/s: Ki of target = v + Ki * integral(v - v_measured).
    integral_gain: 0.5
    # s: the measured velocity averages over the whole PWM periods spanning at least this.
    velocity_window: 1.0
    # s: no /cmd_vel for this long stops the output (0 = never).
    command_timeout: 1.0
    # Hz: the PWM command is re-sent (the driver's watchdog stops the output
    # after its command_timeout, 0.5 s by default) and the status published.
    publish_rate: 20.0
    # V: on-voltage of the PWM; the map must have been built for it (read only).
    amplitude: 12.0
