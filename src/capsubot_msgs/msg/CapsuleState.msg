# Mechanical state of the capsule robot (paper eqs. 1-5), from the
# simulator. Published on /capsubot/state (reliable; sensor-data subscribers
# match it too).

# stamp: the (simulated) time this state holds at.
std_msgs/Header header

# Housing position in the inertial frame (m) and its velocity (m/s).
float64 x
float64 x_dot

# Core position relative to the housing, spring unstrained at 0 (m), and its
# rate (m/s).
float64 xi
float64 xi_dot

# Solenoid force F_e on the core (N), >= 0.
float64 force

# Friction force F_fr on the housing from the floor (N), eq. (5).
float64 friction

# Voltage applied to the solenoid (V).
float64 voltage

# True while the housing sticks (x_dot = 0 and |c xi - F_e| <= N).
bool stuck
