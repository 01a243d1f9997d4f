# Realism of a real arm of this size, laid over config/uam.yaml (ROS 2 params-file form):
#   uam-case --params-file config/realistic.yaml    or    load_config("config/realistic.yaml")
# Sources of the figures and the reasons: docs/decisions.md §18. Units: docs/parameters.md.
/**:
  ros__parameters:
    sensing:
      joint_encoder_bits: 14          # 14-bit absolute magnetic encoder on each joint (2 pi / 16384 = 0.38 mrad)
      joint_encoder_noise: 1.0e-4     # rad RMS (about a quarter of its resolution)
      motor_encoder_bits: 14          # motor side, reflected to the joint
      motor_encoder_noise: 1.0e-4
      velocity_cutoff: 100.0          # Hz: backward difference of the encoder through a first-order low-pass
      force_noise: [0.01, 0.01]       # N RMS: a small 6-axis F/T sensor at 1 kHz
      force_bias: [0.05, 0.05]        # N, std of the offset left after taring, per run
      accel_noise: [0.01, 0.01]       # m/s^2 RMS: a MEMS accelerometer at 1 kHz
      # the vehicle's (engine uam): motion-capture odometry fused with the IMU, and the IMU itself
      odometry_position_noise: 5.0e-4 # m RMS: a motion-capture system's 0.1-0.5 mm, fused at 1 kHz
      odometry_attitude_noise: 2.0e-3 # rad RMS (0.11 deg)
      odometry_velocity_noise: 5.0e-3 # m/s RMS: the estimator's differentiated position
      odometry_rate_noise: 1.1e-3     # rad/s RMS: the gyro, passed through
      imu_gyro_noise: 1.1e-3          # rad/s RMS: ICM-20602, 4 mdps/sqrt(Hz) over a 250 Hz band
      imu_accel_noise: 1.6e-2         # m/s^2 RMS: ICM-20602, 100 ug/sqrt(Hz) over a 250 Hz band
    actuation:
      delay: 1                        # ticks: one period on the bus between controller and drives
      torque_constant_error: 0.03     # 3 % (std) per joint and run
    model_error:
      inertial: 0.10                  # +-10 % masses, inertias, centres of mass, motor inertias
      compliance: 0.20                # +-20 % cable stiffness and damping, tether stiffness
