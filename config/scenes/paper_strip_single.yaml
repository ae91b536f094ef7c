# The paper's model of its calibration specimen (Fig. 8), with the modelling choices of paper_strip.yaml:
# a 1.5 mm plane-strain strip per unit depth, fully doped, 10 mm free, no gravity. Compare single.yaml.
name: paper_strip_single
section: strip
length_m: 0.010
gravity_m_per_s2: 0.0
default_field_tesla: 0.010
host:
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
fabrication:                # scatter of the specimens made: ASSUMED 1 deg in angle; the core is the whole rod (no length spread)
  angle_sigma_deg: 1.0
  core_length_sigma_m: 0.0
