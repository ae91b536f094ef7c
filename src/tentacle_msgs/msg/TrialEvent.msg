# A trial's milestone or metadata record (recorded in the bag so a trial explains itself).
std_msgs/Header header
string trial_id              # unique id of the trial (also the bag's folder name)
string event                 # "start", "design", "reference", "setpoint", "settled", "end", "error", "metadata"
string scenario              # "A", "B", "C", "single-ramp", or "custom"
uint32 setpoint_index        # index into the field ramp (for "setpoint" and "settled")
float64 field_tesla          # T, field at the event
string detail_json           # JSON object with the event's details (config, versions, git commit, ...)
