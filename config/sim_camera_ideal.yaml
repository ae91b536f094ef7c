# The PERFECT simulated plant (no reality gap: the design's own model, the tentacle exactly as designed),
# for tests and benchmarks that need the plant to equal the design. Otherwise as config/sim_camera.yaml.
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
    model: elastica
    remanence_scale: 1.0
    modulus_scale: 1.0
    twist_deg: 0.0
    field_gain: 1.0
    angle_error_deg: 0.0
    segment_length_mean_m: 0.0
    segment_length_sigma_m: 0.0
    seed: 0
