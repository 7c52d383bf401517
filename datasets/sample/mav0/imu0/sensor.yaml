# Default imu sensor yaml file
sensor_type: imu
comment: tagloop simulated IMU

# Sensor extrinsics wrt. the body-frame.
T_BS:
  cols: 4
  rows: 4
  data: [1, 0, 0, 0,
         0, 1, 0, 0,
         0, 0, 1, 0,
         0, 0, 0, 1]
rate_hz: 120

# inertial sensor noise model parameters (static)
gyroscope_noise_density: 0.0004564354645876384
gyroscope_random_walk: 0
accelerometer_noise_density: 0.0027386127875258306
accelerometer_random_walk: 0
