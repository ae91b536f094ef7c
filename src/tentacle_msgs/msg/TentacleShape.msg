# A tentacle centreline, for visualisation and ground truth (the simulated plant publishes the truth).
std_msgs/Header header       # frame_id "tentacle_base"
float64[] s                  # m, arc length of each centreline node from the clamp
float64[] x                  # m, x of each node in tentacle_base
float64[] y                  # m, y of each node in tentacle_base
float64[] poi_x              # m, x of each core centroid
float64[] poi_y              # m, y of each core centroid
float64 field_tesla          # T, field this shape was solved for
float64[] phi                # rad, magnetisation angles of the tentacle
string model                 # forward model that produced it
bool valid                   # converged and stable
