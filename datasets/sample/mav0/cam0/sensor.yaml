# General sensor definitions.
sensor_type: camera
comment: tagloop software camera

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [0, -1, 0, 0,
         1, 0, 0, 0,
         0, 0, 1, 0,
         0, 0, 0, 1]

# Camera specific definitions.
rate_hz: 30
resolution: [320, 240]
camera_model: pinhole
intrinsics: [190.6805748150736, 190.6805748150736, 159.5, 119.5]
distortion_model: radial-tangential
distortion_coefficients: [0, 0, 0, 0]
