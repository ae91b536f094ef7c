# The paper's own model of its tentacle (its COMSOL column of Table I), as far as the paper and the
# reachable sets pin it down. SI units. Compare config/scenes/tentacle.yaml (the tentacle as built).
# - 2D plane strain per unit depth: the diameters below are in-plane thicknesses, E' = E/(1 - nu^2) = 4E/3.
# - No gravity: with gravity (9.81) the strip cannot make scenario A at 5 mT in either core placement
#   (best match needs 2.2-2.7x the size; `tentacle paper` shows the reachable sets).
# - Cores ending at 14, 28 and 42 mm ("at 14 mm centres"): centred in each third (7, 21, 35 mm) the
#   strip without gravity misses A by 0.51 mm and C by 0.28 mm.
name: paper_strip
section: strip
length_m: 0.042
gravity_m_per_s2: 0.0
default_field_tesla: 0.005
host:                       # Ecoflex 00-30
  diameter_m: 0.002         # strip thickness (in plane)
  youngs_modulus_pa: 69000.0
  poisson_ratio: 0.5
  density_kg_per_m3: 1070.0
cores:                      # NdFeB-doped Ecoflex strips inside the host strip
  length_m: 0.007
  diameter_m: 0.0015        # core strip thickness (in plane)
  youngs_modulus_pa: 91000.0
  density_kg_per_m3: 1860.0
  remanence_tesla: 0.107
  centres_m: [0.0105, 0.0245, 0.0385]
fabrication:                # scatter of the tentacles made to one design: ASSUMED the same as tentacle.yaml's
  angle_sigma_deg: 1.0
  core_length_sigma_m: 0.00043
