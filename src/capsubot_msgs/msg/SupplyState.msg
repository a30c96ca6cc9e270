# State of the programmable supply as the driver (or the simulator standing
# in for it) sees it. Published on /capsubot/supply_state.

std_msgs/Header header

# Which backend executes the schedule: "sim" or "scpi".
string backend

# Instrument identity (*IDN? reply for SCPI, the simulator's name for sim),
# empty while not connected.
string identity

# VISA resource string (SCPI) or the schedule topic (sim).
string resource

# True while the instrument answers.
bool connected

# True when the output relay is on and a nonzero schedule may be applied.
bool output_enabled

# True while a schedule (list) is running on the instrument.
bool running

# Node/driver state: "unconfigured", "inactive", "active", "finalized", or
# "fault": configured but the output device is not connected, or the output
# was latched off after a loss of supervision (stop_reason says why; the
# driver is then inactive until activated again).
string state

# The running schedule: on-voltage (V), period (s), duty (0..1), sequence.
float64 voltage_setpoint
float64 period
float64 duty
uint64 schedule_sequence

# Read back from the instrument: volts and amperes; NaN when unknown.
float64 measured_voltage
float64 measured_current

# Empty when healthy; otherwise what went wrong (connection lost, instrument
# error, watchdog...).
string fault

# Why the output is in its current state when not by command (e.g.
# "watchdog: no command for 0.50 s"), empty otherwise.
string stop_reason

# Why the latest command was rejected; empty when it was accepted.
string last_rejection

# header.stamp of the latest PwmCommand received (accepted or not), so a
# sender can tell whether last_rejection is about its command.
builtin_interfaces/Time last_command_stamp
