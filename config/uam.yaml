# uam_impedance: every default parameter, in the ROS 2 params-file form.
# All values sit under /** so each node (plant, planner, observer, controller, recorder)
# takes the ones it declares. Units and allowed ranges: docs/parameters.md
# (generated from uam_control/config.py). Gain profiles are laid over this file:
# config/profile_tuned.yaml (default) and config/profile_paper.yaml (Table 2).
/**:
  ros__parameters:
    case: case2
    arm:
      link_lengths: [0.12, 0.12, 0.12]          # Table 1, a_i (m)
      link_masses: [0.20, 0.15, 0.10]           # kg (not given by the paper)
      link_com: [0.5, 0.5, 0.5]                 # centre of mass at mid-link
      link_inertias: [2.4e-4, 1.8e-4, 1.2e-4]   # m a^2 / 12, kg m^2
      base_position: [0.10, 0.05]               # joint 1 in the body frame [x, z] (m)
      tool_length: 0.10                         # end of link 3 to the gripper point (m)
      gripper_mass: 0.10                        # kg
      gravity: [0.0, 9.81]                      # body frame, z down (m/s^2)
      joint_lower: [-0.6, -0.3, -0.3]           # rad
      joint_upper: [1.8, 2.4, 2.4]              # rad
      joint_damping: [0.005, 0.005, 0.005]      # N m s/rad
    transmission:
      motor_inertia: [2.0e-3, 1.5e-3, 1.0e-3]   # J_m reflected to the joint (kg m^2)
      motor_damping: [0.02, 0.02, 0.02]         # D_m (N m s/rad)
      cable_stiffness: [4000.0, 3000.0, 2000.0] # K (N m/rad)
      cable_damping: [1.0, 0.8, 0.5]            # D_c (N m s/rad): about 20% of critical on the motor side
      torque_limit: [6.0, 4.0, 2.5]             # tau_max (N m)
    target:
      mass: 0.1                                  # m_e (kg)
      stiffness: 25.0                            # K_e (N/m)
      damping: 2.0                               # B_e (N s/m)
      grasp_stiffness: 3000.0                    # k_g (N/m)
      grasp_damping: 20.0                        # b_g (N s/m)
      anchor_offset: [0.0, 0.0]                  # tether anchor - initial gripper point (m)
    disturbance:
      seed: 2024
      force_amplitude: [1.0, 1.0]                # RMS force at the gripper: gusts, rotor downwash (N)
      base_accel_amplitude: [0.5, 0.5]           # RMS hover acceleration of the quadrotor (m/s^2)
      frequency_min: 0.2                         # Hz
      frequency_max: 10.0                        # Hz
      components: 16
    simulation:
      dt: 0.001                                  # 1 kHz, as the paper
      substeps: 4                                # RK4 sub-steps per period (test_plant: step-size study)
    impedance:
      mass: [1.0, 1.0]                           # M_x (kg)
      damping: [40.0, 40.0]                      # B_x (N s/m): critically damped with M_x, K_x
      stiffness: [400.0, 400.0]                  # K_x (N/m)
    controller:
      algorithm: fontsm_dob
      fontsm:
        k: [30.0, 30.0]
        r: [0.5, 0.5]
        beta: [0.5, 0.5]
        eta: [5.0, 5.0]
        h: [300.0, 300.0]
        boundary_layer: [0.0, 0.0]
        fractional_derivative: caputo
        fractional_difference: backward          # docs/decisions.md §17
      fontsm_dob:
        k: [30.0, 30.0]
        r: [0.5, 0.5]
        beta: [0.5, 0.5]
        eta: [5.0, 5.0]
        h: [300.0, 300.0]
        boundary_layer: [0.0, 0.0]
        fractional_derivative: caputo
        fractional_difference: backward          # docs/decisions.md §17
      dob:
        gain: [200.0, 200.0]                     # l (1/s), Table 2
        form: auxiliary
      pd_leso:
        omega_o: [500.0, 500.0]                  # Table 2
        omega_c: [800.0, 800.0]
      # The benchmark's baselines (not in the paper): docs/controllers.md
      computed_torque:
        omega: [100.0, 100.0]
        zeta: [1.0, 1.0]
      computed_torque_dob:
        omega: [100.0, 100.0]
        zeta: [1.0, 1.0]
      super_twisting:
        lam: [30.0, 30.0]
        k1: [47.0, 47.0]                         # 1.5 sqrt(L), L = 1000 m/s^3
        k2: [1100.0, 1100.0]                     # 1.1 L
      nullspace:
        stiffness: [0.5, 0.5, 0.5]
        damping: [0.05, 0.05, 0.05]
    reference:
      frame: body                                # body (the paper) or world (engine uam: from /odometry)
      compensation_time_constant: 0.0            # s, world frame: low-pass of the pose (0 = as it is)
    # Realism (docs/decisions.md §18): all off here, as in the paper's simulation; the
    # typical values of a real arm are in config/realistic.yaml.
    sensing:
      joint_encoder_bits: 0                      # 0 = exact q
      joint_encoder_noise: 0.0                   # rad RMS
      motor_encoder_bits: 0
      motor_encoder_noise: 0.0
      velocity_cutoff: 0.0                       # 0 = exact qdot; else Hz of the differentiator's low-pass
      force_noise: [0.0, 0.0]                    # N RMS
      force_bias: [0.0, 0.0]                     # N, std of a per-run bias
      accel_noise: [0.0, 0.0]                    # m/s^2 RMS
      odometry_position_noise: 0.0               # m RMS per axis (engine uam: /odometry)
      odometry_attitude_noise: 0.0               # rad RMS about each body axis
      odometry_velocity_noise: 0.0               # m/s RMS per axis
      odometry_rate_noise: 0.0                   # rad/s RMS per axis
      imu_gyro_noise: 0.0                        # rad/s RMS per axis (/imu)
      imu_accel_noise: 0.0                       # m/s^2 RMS per axis
    actuation:
      delay: 0                                   # ticks
      torque_constant_error: 0.0                 # relative std, per joint and run
    model_error:
      inertial: 0.0                              # uniform +-a on masses, inertias, COMs, motor inertias
      compliance: 0.0                            # uniform +-a on cable K, D_c and the tether stiffness
      link_mass_factor: 1.0                      # true / nominal, one parameter at a time
      link_inertia_factor: 1.0                   # (the benchmark's sweeps, config/bench_robustness.yaml)
      motor_inertia_factor: 1.0
      cable_stiffness_factor: 1.0
      cable_damping_factor: 1.0
      target_stiffness_factor: 1.0
      torque_constant_factor: 1.0
    # The coupled aircraft (engine uam, docs/decisions.md §29): PX4's x500 model
    # (PX4-gazebo-models models/x500_base, models/x500), its 4 rotors lumped into the airframe.
    vehicle:
      mass: 2.0643                               # base_link 2.0 + 4 rotors x 0.01608 (kg)
      inertia: [0.02384, 0.02394, 0.04400]       # base_link + rotors about the CoM (kg m^2)
      arm_length: 0.24607                        # rotors at (+-0.174, +-0.174) m
      thrust_max: 8.54858                        # motorConstant 8.54858e-6 x maxRotVelocity 1000^2 (N)
      thrust_min: 0.0                            # N
      motor_time_constant: 0.025                 # timeConstantDown (Up: 0.0125) (s)
      moment_coefficient: 0.016                  # momentConstant (m)
      drag_area: [0.04, 0.04, 0.15]              # C_d A estimate from the x500 collision box (m^2)
      air_density: 1.225                         # ISA sea level (kg/m^3)
      arm_mount: [-0.20, 0.05]                   # arm frame B in the body frame [x, z] (m)
    flight_controller:
      mode: position
      position_rate: 50.0                        # Hz (attitude and rate: every tick)
      position_p: [0.95, 1.0]                    # PX4 MPC_XY_P, MPC_Z_P
      velocity_p: [1.8, 4.0]                     # PX4 MPC_XY_VEL_P_ACC, MPC_Z_VEL_P_ACC
      velocity_i: [0.4, 2.0]                     # PX4 MPC_XY_VEL_I_ACC, MPC_Z_VEL_I_ACC
      velocity_d: [0.2, 0.0]                     # PX4 MPC_XY_VEL_D_ACC, MPC_Z_VEL_D_ACC
      velocity_max: [12.0, 3.0]                  # PX4 MPC_XY_VEL_MAX, MPC_Z_VEL_MAX_UP
      tilt_max: 0.7854                           # PX4 MPC_TILTMAX_AIR 45 deg
      attitude_p: [6.5, 6.5, 2.8]                # PX4 MC_ROLL_P, MC_PITCH_P, MC_YAW_P
      rate_max: [3.84, 3.84, 3.49]               # PX4 MC_ROLLRATE_MAX 220, MC_YAWRATE_MAX 200 deg/s
      rate_p: [20.0, 20.0, 5.0]                  # 1/s (see docs/decisions.md §29)
      rate_i: [25.0, 25.0, 2.5]
      rate_d: [0.4, 0.4, 0.0]
      rate_integral_limit: [40.0, 40.0, 5.0]     # rad/s^2
    wind:
      mean: [0.0, 0.0, 0.0]                      # world [x, y, z] (m/s)
      speed_20ft: 0.0                            # W_20 (m/s): 0 = no turbulence
      altitude: 10.0                             # m
      airspeed_min: 1.0                          # m/s
    case1:
      kind: step
      duration: 5.0
      move_time: 5.0
      start: [0.25, 0.35]                        # home point (the paper gives none)
      goal: [0.4, 0.3]                           # Case 1 step target
      ik_seed: [0.0, 0.9, 0.9]
    case2:
      kind: quintic
      duration: 5.0
      move_time: 5.0                             # T = 5 s
      start: [0.482, 0.160]
      goal: [0.312, 0.384]
      ik_seed: [0.0, 0.9, 0.9]
    hover:                                       # not the paper's: station keeping (the benchmark's coupled family)
      kind: hold                                 # the desired point stays at start
      duration: 5.0
      move_time: 5.0                             # unused by a hold
      start: [0.25, 0.35]                        # Case 1's home point
      goal: [0.25, 0.35]                         # unused by a hold
      ik_seed: [0.0, 0.9, 0.9]
