# The lab's node graph, started by `tentacle up` (our replacement for `ros2 launch`).
# Each node runs as its own process: `<executable> --ros-args --params-file <params_file>`.
# Paths are relative to this file's folder's parent (the repository root).
lab:
  startup_timeout_s: 60.0     # how long `tentacle up` waits for every node to appear in the ROS graph
  shutdown_timeout_s: 10.0    # SIGINT, then after this long SIGTERM, then SIGKILL
  view: true                  # also start the viewer bridge (`tentacle view`, Foxglove on ws://127.0.0.1:8765)
  view_params_file: config/viewer.yaml   # its host, port and topics (`tentacle up --no-view`: none)
  nodes:
    coil_driver:
      executable: coil_driver_node
      params_file: config/coil_driver.yaml
      restart: true           # a crashed driver comes back (it starts with the field at zero)
    tentacle_design:
      executable: tentacle_design_node
      params_file: config/tentacle_design.yaml
      restart: true
    sim_camera:               # the simulated plant and camera; leave it out with real hardware
      executable: sim_camera_node
      params_file: config/sim_camera.yaml
      restart: true
    vision:
      executable: vision_node
      params_file: config/vision.yaml
      restart: true
