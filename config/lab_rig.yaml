# A real lab: the coil driver on programmable supplies (scpi backend), a real camera (camera_node),
# vision, design and the viewer; no simulated plant. `tentacle up --config config/lab_rig.yaml`.
# Before the first run: set the supplies' VISA resources and model in config/coil.yaml
# (backends.scpi), the camera's source in config/camera_node.yaml, and check the supply with
# `tentacle coil check` (docs/rig.md). Paths are relative to the repository root.
lab:
  startup_timeout_s: 60.0
  shutdown_timeout_s: 10.0    # SIGINT (the driver ramps to 0 A and switches the outputs off), then SIGTERM
  view: true
  view_params_file: config/viewer.yaml
  nodes:
    coil_driver:
      executable: coil_driver_node
      params_file: config/coil_driver_rig.yaml
      restart: true           # a crashed driver comes back: it re-identifies and re-initialises the supply
    camera:
      executable: camera_node
      params_file: config/camera_node.yaml
      restart: true
    tentacle_design:
      executable: tentacle_design_node
      params_file: config/tentacle_design.yaml
      restart: true
    vision:
      executable: vision_node
      params_file: config/vision.yaml
      restart: true
