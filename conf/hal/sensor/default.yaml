# Realistic sensor parameters (cpsmc/hal/sensors.py), shared by hal=sim and hal=can.
cpr: 2048             # encoder counts per wheel turn (quadrature)
wheel_radius: 0.04    # m, the encoder's wheel (virtual on the ode plant)
imu_mount: 0.02       # m from the pivot along the rod
gyro_noise: 0.003     # rad/s per sample
gyro_bias: 0.01       # rad/s
accel_noise: 0.05     # m/s^2 per sample
accel_bias: 0.02      # m/s^2
imu_rate_hz: 1000.0
imu_latency_s: 0.001
