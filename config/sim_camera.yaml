# Parameters of the simulated plant and camera (ROS params-file format). SI units unless named _deg.
sim_camera:
  ros__parameters:
    # phi_deg: [90.0, 90.0, 90.0]   # set to override the latched design topic
    scene_file: ""
    rate_hz: 15.0
    field_cache_resolution_tesla: 2.0e-5   # solved-field grid; shapes between are interpolated (< 0.1 um)
    render_deadband_tesla: 5.0e-6   # redraw when the field moves more (the read-back jitters by a few uT)
    initial_field_tesla: 0.0
    width_px: 1280              # config/camera.yaml
    height_px: 1024
    px_per_m: 20000.0
    origin_u_px: -1.0           # -1: centred
    origin_v_px: -1.0           # -1: 12% from the top
    encoding: bgr8
    background_level: 200.0     # light background; e.g. 40 for a dark one
    noise_sigma: 2.0
    blur_sigma_px: 0.8
    lighting_gradient: 0.10
    vignetting: 0.10
    distractors: false
    reference_square_m: 0.005
    working_distance_m: 0.2
    # The reality gap (docs/contract.md; only the plant reads these). A plausible real tentacle, after the paper:
    # its experiment deflected 0.4-0.66 of its model; it names twist, core lengths of 7.4 +- 0.43 mm
    # (7.0 designed) and uncertain material constants. Chosen: Br 22 % low (the NdFeB loading of a
    # cast core), a 5 % coil-constant error the driver's read-back cannot see, 15 deg of twist:
    # moment x 0.716 (28 % low); silicone 10 % stiffer than the data sheet; angle error 1 deg (sigma).
    # config/sim_camera_ideal.yaml is the perfect plant (the design's own model, no deviation).
    model: shooting             # each core as made, by shooting; elastica = the design's model (mean cores)
    remanence_scale: 0.78       # actual Br / scene.yaml's
    modulus_scale: 1.10         # actual E / scene.yaml's (host and cores)
    twist_deg: 15.0             # out-of-plane twist: only cos(twist) of the moment stays in plane
    field_gain: 0.95            # actual field / the field the coil driver reports
    angle_error_deg: 1.0        # sigma of each segment's magnetisation angle, new for each tentacle made
    segment_length_mean_m: 0.0074   # the paper's measured cores (0 = nominal)
    segment_length_sigma_m: 0.00043
    # The rig (assumptions, not measurements): the rod is held in silicone, so the clamp turns with the
    # moment it carries, as much as 1.5 mm more of free host rod would (c = 1.5e-3 m / EI_host,
    # EI_host = 5.42e-8 N m^2: the 2 mm host at 69 kPa), and 5 mg of glue sits at the tip.
    clamp_compliance_rad_per_nm: 2.768e+4   # rad/(N m); 0 = rigid
    tip_mass_kg: 5.0e-6                     # kg; 0 = none
    seed: 0                     # fabrication and sensor noise
