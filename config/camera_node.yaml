# Parameters of camera_node (node `camera`) on a real rig (config/lab_rig.yaml; docs/rig.md).
camera:
  ros__parameters:
    # a folder of images (sorted by name), a video file, /dev/video0 (or an index, "0"),
    # or pylon / pylon:SERIAL for a Basler camera (make setup EXTRAS=pylon)
    source: /dev/video0
    fps: 15.0                  # 0: as fast as the source gives frames
    loop: true                 # file sources start again at their end
    exposure_us: -1.0          # -1: leave the device's setting
    gain_db: -1.0              # -1: leave the device's setting (V4L2: the driver's own units)
    frame_id: camera
    encoding: ""               # "" as the camera gives; mono8 or bgr8 to convert
    # the lens calibration in the ROS camera_info format, written by
    # `tentacle measure --calibrate BOARD.png ... --calibrate-out config/lens.yaml` ("" = uncalibrated)
    camera_info_file: ""
