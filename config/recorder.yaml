# The trial recorder (tentacle_lab.recorder): which topics go into the bag and how.
# One entry per topic in topics / topic_types / topic_qos (same order). QoS kinds match the
# publishers: reliable (volatile, depth 100), latched (reliable + transient local), sensor (best effort,
# like qos_profile_sensor_data; cameras).
recorder:
  ros__parameters:
    bag_path: ""              # "" = bags/trial_<date>_<time>; `tentacle record -o BAG` sets it
    storage: mcap             # mcap (default) or sqlite3
    trial_id: ""
    camera_topics: ["/camera/image_raw"]
    camera_decimation: 1      # record every n-th camera frame; 0: no frames, 1: all
    chunk_bytes: 262144       # MCAP chunk size: a SIGKILL loses at most one chunk
    flush_period_s: 0.5       # and at most this much time
    topics:
      - /trial/events
      - /trial/design
      - /coil_driver/field
      - /coil_driver/state
      - /camera/image_raw
      - /camera/camera_info
      - /vision/deflections
      - /sim_camera/ground_truth
      - /sim_camera/shape
      - /diagnostics
    topic_types:
      - tentacle_msgs/msg/TrialEvent
      - tentacle_msgs/msg/TentacleDesign
      - sensor_msgs/msg/MagneticField
      - tentacle_msgs/msg/CoilState
      - sensor_msgs/msg/Image
      - sensor_msgs/msg/CameraInfo
      - tentacle_msgs/msg/SegmentDeflections
      - tentacle_msgs/msg/SegmentDeflections
      - tentacle_msgs/msg/TentacleShape
      - diagnostic_msgs/msg/DiagnosticArray
    topic_qos: [reliable, latched, reliable, reliable, sensor, sensor, reliable, reliable, reliable, reliable]
