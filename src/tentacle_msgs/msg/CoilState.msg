# What the Helmholtz coil is doing now, as read back from the backend (not what was commanded).
std_msgs/Header header
float64 field_tesla          # T, signed field along -y at the tentacle (actual, from the measured current)
float64 setpoint_tesla       # T, the field currently commanded (after rate limiting)
float64 target_tesla         # T, the setpoint the ramp is heading to
float64 current_a            # A, coil current (read back)
float64 voltage_v            # V, supply voltage applied
float64 temperature_c        # degC, coil temperature (thermal model or sensor)
bool enabled                 # output enabled
bool fault                   # a fault latched; goals are refused until reset
string fault_reason          # why (empty when no fault)
string lifecycle_state       # "unconfigured", "inactive", "active", "finalized"
string backend               # "sim", or the hardware backend's name
