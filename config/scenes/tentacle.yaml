# The scene of docs/contract.md: the paper's three-segment tentacle as built (round rod). SI units throughout.
# Frame tentacle_base: origin at the clamp, x right (camera image), y up, z towards the camera.
name: tentacle
section: round              # round sections of the diameters below
length_m: 0.042             # free length, clamp (s = 0) to tip (s = L)
gravity_m_per_s2: 9.81      # along -y
default_field_tesla: 0.005  # signed component along -y (positive points clamp -> tip)
clamp_compliance_rad_per_nm: 0.0   # the clamp's rotation per unit clamp moment, theta(0) = c M(0); 0 = rigid
tip_mass_kg: 0.0            # a point mass at the tip (glue, a marker bead); `tentacle calibrate` fits both (docs/calibration.md)
host:                       # Ecoflex 00-30
  diameter_m: 0.002
  youngs_modulus_pa: 69000.0
  poisson_ratio: 0.5
  density_kg_per_m3: 1070.0
cores:                      # NdFeB-doped Ecoflex, embedded concentrically
  length_m: 0.007
  diameter_m: 0.0015
  youngs_modulus_pa: 91000.0
  density_kg_per_m3: 1860.0
  remanence_tesla: 0.107    # Br; magnetisation magnitude Br / mu0
  centres_m: [0.007, 0.021, 0.035]
fabrication:                # scatter of the tentacles made to one design (standard deviations, per tentacle)
  angle_sigma_deg: 1.0      # each segment's magnetisation angle: ASSUMPTION (the paper's "about a degree"; `tentacle calibrate` measures it from >= 3 tentacles)
  core_length_sigma_m: 0.00043  # each core's length about its centre: MEASURED by the paper (7.4 +- 0.43 mm cores; the 0.4 mm mean offset is calibrated, not a tolerance)
