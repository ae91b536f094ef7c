# The viewer bridge (`tentacle view`, started by `tentacle up` when config/lab.yaml says view: true):
# a Foxglove WebSocket server serving the lab's topics under their ROS names.
# One entry per topic in topics / topic_types / topic_kinds (same order). Kinds: frames (best effort,
# depth 1, subscribed only while a viewer watches), stream (best effort, depth 10), latched (reliable,
# transient local). The viewer may drop any message; the lab never waits for it.
viewer:
  ros__parameters:
    host: 127.0.0.1           # this machine only; 0.0.0.0 serves every network the machine is on (README)
    port: 8765
    message_backlog: 24       # messages queued per viewer before the oldest is dropped
    latched_refresh_s: 1.0    # resend the latched design this often (viewers that connect later)
    max_frame_rate_hz: 20.0   # frames per second of each camera topic to viewers (0: every frame)
    topics:
      - /camera/image_raw
      - /vision/debug_image
      - /camera/camera_info
      - /vision/deflections
      - /sim_camera/ground_truth
      - /sim_camera/shape
      - /coil_driver/field
      - /coil_driver/state
      - /trial/events
      - /trial/design
      - /tentacle_design/current_design
      - /diagnostics
    topic_types:
      - sensor_msgs/msg/Image
      - sensor_msgs/msg/Image
      - sensor_msgs/msg/CameraInfo
      - tentacle_msgs/msg/SegmentDeflections
      - tentacle_msgs/msg/SegmentDeflections
      - tentacle_msgs/msg/TentacleShape
      - sensor_msgs/msg/MagneticField
      - tentacle_msgs/msg/CoilState
      - tentacle_msgs/msg/TrialEvent
      - tentacle_msgs/msg/TentacleDesign
      - tentacle_msgs/msg/TentacleDesign
      - diagnostic_msgs/msg/DiagnosticArray
    topic_kinds: [frames, frames, stream, stream, stream, stream, stream, stream, stream, latched, latched, stream]
