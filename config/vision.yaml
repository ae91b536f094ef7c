# Parameters of the vision node (ROS params-file format). SI units.
vision:
  ros__parameters:
    px_per_m: 0.0               # image scale, px/m; 0 = measure it from the calibration square
    reference_square_m: 0.005   # side of the printed calibration square (config/camera.yaml)
    min_contrast: 30.0          # grey levels a core must be darker than the rod around it
    scene_file: ""              # a name in config/scenes/ or a file; "" = the `scene` parameter
    publish_debug: true
    debug_every_n: 1
    debug_scale: 0.5
    auto_reference: false       # true: the first measurable frame becomes the reference
    rod_kind: cores             # cores (dark cores show in the rod) or uniform (a rod of one grey, e.g. fully doped)
    hangs_towards: down         # image direction the rod hangs: down (clamp at the top), up, left, right
    rod_length_m: 0.0           # the rod's free length; 0 = the scene's (config/scene.yaml)
    scale_from_rod_length: false  # with px_per_m 0: the scale from the rod's length in the reference
    lens_calibration_file: ""   # JSON from `tentacle measure --calibrate-out` ('' = no lens calibration)
    # roi_px: [0, 0, 1280, 1024]  # where the reference looks for the rod (unset = the whole frame)
    # The base mode (no reference frame): every frame measured on its own from where the rod leaves its
    # base (a clamp's edge, a catheter's exit), traced to its tip. Needs px_per_m for metres.
    # base_px: [640.0, 123.0]   # [u, v] px (unset = the reference mode)
    base_direction_deg: 270.0   # the direction it leaves in, on screen, counter-clockwise from +u (270: down)
    # clamp_px: [640.0, 123.0]  # point at the clamp when the reference frame is ambiguous (unset = found)
