# The trial recorder (tentacle_lab.recorder): which topics go into the bag and how.
# One entry per topic in topics / topic_types / topic_qos (same order). QoS kinds match the
# publishers: reliable (volatile, depth 100), latched (reliable + transient local), sensor (best effort,
# like qos_profile_sensor_data; cameras).
recorder:
  ros__parameters:
    bag_path: ""              # "" = bags/trial_<date>_<time>; `tentacle record -o BAG` sets it
    storage: mcap             # the only storage written (old .db3 bags are still read)
    compression: zstd         # MCAP chunk compression: zstd (default), lz4 or none; lossless
    trial_id: ""
    camera_topics: ["/camera/image_raw"]
    # Camera frames are stored raw and lossless. Every frame the trial measures is kept: those stamped
    # inside a measurement window [settled, next setpoint/end/error) and the vision's reference.
    # Of the rest, every n-th (camera_decimation; `tentacle trial --camera-every N` sets it;
    # 0: no frames at all, not even measured ones) and at most one per camera_outside_period_s.
    camera_decimation: 1
    camera_keep_measured: true
    camera_outside_period_s: 15.0   # 0: no limit (every n-th frame of the whole trial)
    camera_grey_as_mono8: true      # a grey bgr8/rgb8 frame (three equal channels) stored as mono8: lossless, a third the size
    camera_lookback_s: 0.5          # frames held this long for an event that claims them (memory: ~8 frames)
    chunk_bytes: 262144       # MCAP chunk size: a SIGKILL loses at most one chunk
    flush_period_s: 0.5       # and at most this much time
    write_queue: 64           # messages handed to a writer thread (zstd there, not in the receiving callback)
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
