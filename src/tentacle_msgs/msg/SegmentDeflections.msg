# Measured (or simulated) deflections of each magnetised segment's point of interest (core centroid),
# relative to the reference frame of the unactuated tentacle (field 0, gravity on). SI units, REP 103.
std_msgs/Header header      # stamp of the camera frame measured; frame_id "tentacle_base"
float64[] dx                # m, lateral deflection of each segment's core centroid (+x right in the image)
float64[] dy                # m, vertical deflection of each core centroid (+y up)
float64[] confidence        # 0..1 per segment: how sure the measurement is (0 where not found)
float64[] x                 # m, absolute x of each core centroid in tentacle_base
float64[] y                 # m, absolute y of each core centroid in tentacle_base
float64 tip_dx              # m, lateral deflection of the rod's tip (NaN where the tip was not found)
float64 tip_dy              # m, vertical deflection of the tip (NaN where not found)
bool valid                  # false: no number above may be used; status says why
string status               # "ok", or why the frame could not be measured (in words)
string source               # "vision", "ground_truth", ... (who produced the numbers)
