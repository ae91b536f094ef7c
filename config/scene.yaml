# The scene of SPEC §1: the paper's three-segment tentacle. SI units throughout.
# Frame tentacle_base: origin at the clamp, x right (camera image), y up, z towards the camera.
scene:
  name: paper_tentacle
  length_m: 0.042             # free length, clamp (s = 0) to tip (s = L)
  gravity_m_per_s2: 9.81      # along -y
  default_field_tesla: 0.005  # signed component along -y (positive points clamp -> tip)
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

# The paper's calibration specimen: 10 mm free, 1.5 mm diameter, fully doped, phi = 90 deg.
single:
  name: single_segment
  length_m: 0.010
  gravity_m_per_s2: 9.81
  default_field_tesla: 0.010
  host:                       # the whole rod is core material
    diameter_m: 0.0015
    youngs_modulus_pa: 91000.0
    poisson_ratio: 0.5
    density_kg_per_m3: 1860.0
  cores:
    length_m: 0.010
    diameter_m: 0.0015
    youngs_modulus_pa: 91000.0
    density_kg_per_m3: 1860.0
    remanence_tesla: 0.107
    centres_m: [0.005]
