# What the coil is doing now, as read back from the backend (not what was commanded).
# The scalars describe the one-axis case (the component along -y); the arrays give every axis and the
# full vector (Bx, By, Bz) in tentacle_base.
std_msgs/Header header
float64 field_tesla          # T, signed field along -y at the tentacle (actual, from the measured current)
float64 setpoint_tesla       # T, the field currently commanded (after rate limiting), along -y
float64 target_tesla         # T, the setpoint the ramp is heading to, along -y
float64 current_a            # A, coil current (read back; the largest |I| of several axes, signed)
float64 voltage_v            # V, supply voltage applied (the largest |V| of several axes, signed)
float64 temperature_c        # degC, coil temperature (thermal model or sensor; the hottest axis)
bool enabled                 # output enabled
bool fault                   # a fault latched; goals are refused until reset
string fault_reason          # why (empty when no fault)
string lifecycle_state       # "unconfigured", "inactive", "active", "finalized"
string backend               # "sim", or the hardware backend's name
float64[] field_vector_tesla     # T, actual (Bx, By, Bz) in tentacle_base
float64[] setpoint_vector_tesla  # T, commanded (Bx, By, Bz), after rate limiting
float64[] target_vector_tesla    # T, the setpoint the ramp is heading to
string[] axis_names              # the axes of config/coil.yaml, in order
float64[] axis_current_a         # A, per axis (read back)
float64[] axis_voltage_v         # V, per axis
float64[] axis_temperature_c     # degC, per axis
float64 total_power_w            # W, I^2 R(T) summed over the axes
float64 hold_remaining_s         # s, until the driver ramps a held field to zero (-1: no hold running)
