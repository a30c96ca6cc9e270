# What the velocity controller decided and why. Published on
# /capsubot/controller_status.

std_msgs/Header header

# Velocity asked for on /cmd_vel (linear.x, m/s; the sign is the direction).
float64 commanded_velocity

# Velocity looked up in the map after closed-loop correction (m/s); equals
# commanded_velocity in open loop.
float64 target_velocity

# Steady-state velocity the map predicts at the chosen point (m/s).
float64 predicted_velocity

# Average velocity measured from tracking over whole PWM periods (m/s); NaN
# while it cannot be measured (measurement_problem says why).
float64 measured_velocity

# Standard uncertainty of measured_velocity (m/s): tracking noise and the gaps between
# frames; NaN with it.
float64 measured_velocity_uncertainty

# Why measured_velocity is NaN (too few frames, a gap longer than a quarter period, no
# period yet); empty while measured.
string measurement_problem

# Chosen PWM command: period (s), duty (0..1), amplitude (V; 0 = stopped).
float64 period
float64 duty
float64 amplitude

# "open_loop" or "closed_loop".
string mode

# Map policy: "nearest" (any T, tau) or "fixed_period" (paper, sect. 8).
string policy

# True when the command is beyond the fastest point in its direction and the
# controller drives at that point instead.
bool saturated

# True when the output is stopped (zero command, timeout or rejection).
bool stopped

# Human-readable reason for the current decision (rejections, timeout...).
string message
