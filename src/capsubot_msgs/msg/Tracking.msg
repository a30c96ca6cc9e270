# Motion tracking of the markers, as the paper's camera gives it (sect. 6):
# absolute positions along the rail. Published on /capsubot/tracking (by the
# simulator reliably, by a tracker typically as sensor data).

# stamp: the exposure time of the frame.
std_msgs/Header header

# Absolute position of the housing (coil) marker along the rail (m).
float64 housing

# Absolute position of the core marker along the rail (m).
float64 core
