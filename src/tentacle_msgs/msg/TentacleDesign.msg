# A magnetisation design accepted by the design service (published latched, transient local).
std_msgs/Header header
float64[] phi                # rad, magnetisation angle of each segment (CCW about +z from the rod tangent)
float64[] grid_phi           # rad, the nearest design on the 15-degree dataset grid
float64 field_tesla          # T, signed component along -y the design is made for
float64[] desired_dx         # m, the requested deflection of each segment
float64[] predicted_dx       # m, by the fast model used to design
float64[] verified_dx        # m, by the physics model named in verified_by
string verified_by           # model name, e.g. "elastica"
bool feasible                # the request lies in the reachable set (within tolerance)
bool stable                  # the verified equilibrium is stable
string method                # design method that produced it
float64 field_angle_rad      # rad, the design field's angle (CCW about +z from -y; 0 = one-axis)
float64[] field_tesla_per_shape      # multi-shape design: the field of each shape, in trial order (else empty)
float64[] field_angle_rad_per_shape  # rad, each shape's field angle
float64[] desired_dx_per_shape       # m, n_shapes x segments, flattened
float64[] verified_dx_per_shape      # m, n_shapes x segments, flattened
