# The lab's node graph, started by `tentacle up` (our replacement for `ros2 launch`).
# Each node runs as its own process: `<executable> --ros-args --params-file <params_file>`.
# Paths are relative to this file's folder's parent (the repository root).
lab:
  domain: 0                   # ROS_DOMAIN_ID of this lab (`tentacle up --domain N`; an environment ROS_DOMAIN_ID wins);
                              # a second lab on this machine needs its own: `tentacle up` refuses a domain in use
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
  watch:                      # what `tentacle trial` watches while it runs (docs/trials.md)
    stall_periods: 12         # a stream is lost after this many of its periods (nominal, or as seen) without a message...
    min_gap_s: 5.0            # ...and never sooner than this (s; a node the lab saw die is lost at once)
    camera_rate_hz: 15.0      # /camera/camera_info and /vision/deflections (config/sim_camera.yaml rate_hz)
    coil_state_rate_hz: 10.0  # /coil_driver/state (the coil driver's state_rate_hz)
    first_message_timeout_s: 30.0   # a trial refuses to start when a watched stream sent nothing in this time
