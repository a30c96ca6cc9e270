# driver_node parameters: the paper's prototype set-up (sect. 6.1): a
# programmable supply in discrete-voltage (list) mode with a 1 ms step,
# periods around the 60..100 ms of Figs. 5-6 (natural period ~91 ms).
# Load with: driver_node --ros-args --params-file driver.yaml
# Doubles must be written with a decimal point (20.0, not 20).
/**/driver_node:  # in any namespace (a plain "driver_node:" is the root namespace's only)
  ros__parameters:
    # 'sim': the simulator executes /capsubot/schedule; 'scpi': a real supply.
    backend: sim
    # VISA resource of the supply (scpi backend): TCPIP::<host>::5025::SOCKET,
    # TCPIP::<host>::inst0::INSTR, ASRL/dev/ttyUSB0::INSTR, USB0::...::INSTR.
    resource: "TCPIP::127.0.0.1::5025::SOCKET"
    # Instrument profile (Keysight N6700 family LIST mode) and its output channel.
    instrument_profile: keysight_n6700
    channel: 1
    # true when other drivers drive other channels of the same instrument (one
    # channel and one VISA session each): the list runs out within
    # instrument_watchdog_delay unless this driver re-arms it (README "Several robots").
    shared_instrument: false
    # Time step of the schedule grid (s): the supply's 1 ms discretisation.
    step: 0.001
    # Limits checked before anything reaches the output. A command beyond
    # them is rejected (supply_state.last_rejection says why). At run time
    # (ros2 param set) they can only be tightened.
    max_voltage: 20.0        # V, highest PWM amplitude U0
    max_current: 2.0         # A, current limit programmed into the supply (CURR)
    # The supply's over-voltage protection (VOLT:PROT) = max_voltage + this (V).
    ovp_margin: 0.5
    min_period: 0.01         # s
    max_period: 1.0          # s
    # Command watchdog: no command for this long (s, 0.02..1) while the output
    # is on latches the output off (the commander went silent); activate the
    # driver again to re-arm. It can only be shortened at run time.
    command_timeout: 0.5
    # Earliest start of a new schedule after its command (s): time for the
    # schedule to reach its executor (DDS to the simulator, or the SCPI upload;
    # on a real N6700 over LAN a MEAS read-back takes ~20 ms and blocks the
    # link). A schedule that starts late is logged as a warning.
    schedule_lead_time: 0.03
    # Read-back of measured voltage/current and periodic supply_state (Hz);
    # it also keeps the instrument watchdog fed (>= 2 per watchdog delay).
    readback_rate: 5.0
    # The supply's own I/O watchdog (OUTP:PROT:WDOG): it turns the output off
    # this many seconds (whole seconds on the N6700) after the last SCPI I/O
    # if the driver, its host or the link dies. Mandatory with the scpi
    # backend: 0 is refused unless unsafe_disable_instrument_watchdog is true.
    instrument_watchdog_delay: 1.0
    unsafe_disable_instrument_watchdog: false
    # Reconnection after a fault: first wait, doubled per failure up to the max (s).
    reconnect_initial_backoff: 0.2
    reconnect_max_backoff: 5.0
    # Supervision deadline (s): while the output may be on, how stale the last
    # confirmed reply of the supply may be (counted from when it was asked). A
    # supply that answers later, or not at all, is a lost link: the output is
    # turned off on a fresh connection and latched, whatever visa_timeout is.
    # It must exceed 1/readback_rate + query_delay + 0.1 s, and
    # 1/readback_rate + supervision_deadline must stay below
    # instrument_watchdog_delay: the driver then turns off a slow or silent
    # supply before the supply's own watchdog would.
    supervision_deadline: 0.5
    # VISA session: I/O and open timeouts (s), terminations, query delay (s);
    # while the output may be on, supervision_deadline cuts the I/O timeout short.
    visa_timeout: 0.5
    visa_open_timeout: 1.0
    read_termination: "\\n"
    write_termination: "\\n"
    query_delay: 0.0
    # Configure and activate on start (true when no lifecycle supervisor runs).
    autostart: false
