# Parameters of the design node (tentacle_design_node --ros-args --params-file config/tentacle_design.yaml)
tentacle_design:
  ros__parameters:
    scene_file: ""                # a name in config/scenes/ or a file; "" = tentacle
    default_field_tesla: 0.005    # T, used when a request gives field_tesla = 0
    max_field_tesla: 0.010        # T, the coil's limit: requests beyond are refused
    cache_dir: ""                 # "" = <repo>/cache (dataset and surrogate, built on first start)
    design_config_file: ""        # "" = config/design.yaml (solver and training settings)
    method: "auto"                # auto | surrogate | surrogate+physics | grid | paper_baseline
    predict_model: "surrogate"    # model for predict requests that name none
