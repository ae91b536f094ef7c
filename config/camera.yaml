# The lab camera (and the simulated one): fronto-parallel to the tentacle's plane, clamp at the top.
# Image x to the right = +x of tentacle_base; image rows grow downwards (y up = smaller row). SI units.
camera:
  width_px: 1280
  height_px: 1024
  px_per_m: 20000.0          # 20 px/mm: the whole 42 mm tentacle fits with the clamp at row ~123
  origin_px: null            # clamp position (u, v) in pixels; null = centred, 12% from the top
  working_distance_m: 0.2    # lens to tentacle (sets the CameraInfo focal length px_per_m * distance)
  encoding: bgr8
# Calibration reference: a white card with a printed black square (side below), at least 1 mm of
# white around it, in the tentacle's plane; the simulated one sits in the top-left corner of the view.
reference:
  square_side_m: 0.005
  card_margin_m: 0.0015
