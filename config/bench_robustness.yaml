# The benchmark's robustness protocol: `uam-bench` (or `uam-bench config/bench_robustness.yaml
# --out results/bench`). Its published leaderboard is docs/leaderboard.md, its kept data
# docs/leaderboard/. Format: a study spec (uam_sim/study/spec.py); what uam-bench makes of it:
# uam_sim/study/bench.py. A plugin enters with `uam-bench --controllers <name> ...`.
name: robustness
description: >
  Every controller on one protocol: nominal and realistic (both cases), each model parameter
  of the plant one at a time over +-25 % (21 values), sensing noise at 0.5-4x the realistic
  level, command delay of 0-40 ticks, the disturbance level x band map (Case 2), and hover and
  both cases on the whole aircraft without wind and at two wind levels, the reference held in
  the arm's frame or in the world (compensated in full, or its slow part only).
profile: tuned
cases: [case1, case2]
controllers: [fontsm_dob, fontsm, pd_leso, computed_torque, computed_torque_dob, super_twisting]
# seeds 2000-2019: disjoint from the published studies' (0-99) and the tunings' (1000-1011,
# 3024 and the tune seeds of config/study_tune.yaml)
seeds: {first: 2000, count: 20}
duration: null
scenarios:
  - name: nominal
  - name: realistic            # config/realistic.yaml's impairments together, as the study's
    overrides:
      sensing.joint_encoder_bits: 14
      sensing.joint_encoder_noise: 1.0e-4
      sensing.motor_encoder_bits: 14
      sensing.motor_encoder_noise: 1.0e-4
      sensing.velocity_cutoff: 100.0
      sensing.force_noise: [0.01, 0.01]
      sensing.force_bias: [0.05, 0.05]
      sensing.accel_noise: [0.01, 0.01]
      model_error.inertial: 0.10
      model_error.compliance: 0.20
      actuation.delay: 1
      actuation.torque_constant_error: 0.03
  - name: link_mass                 # the links' and the gripper's masses: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.link_mass_factor: 0.75}
        '0.775': {model_error.link_mass_factor: 0.775}
        '0.8': {model_error.link_mass_factor: 0.8}
        '0.825': {model_error.link_mass_factor: 0.825}
        '0.85': {model_error.link_mass_factor: 0.85}
        '0.875': {model_error.link_mass_factor: 0.875}
        '0.9': {model_error.link_mass_factor: 0.9}
        '0.925': {model_error.link_mass_factor: 0.925}
        '0.95': {model_error.link_mass_factor: 0.95}
        '0.975': {model_error.link_mass_factor: 0.975}
        '1': {model_error.link_mass_factor: 1}
        '1.025': {model_error.link_mass_factor: 1.025}
        '1.05': {model_error.link_mass_factor: 1.05}
        '1.075': {model_error.link_mass_factor: 1.075}
        '1.1': {model_error.link_mass_factor: 1.1}
        '1.125': {model_error.link_mass_factor: 1.125}
        '1.15': {model_error.link_mass_factor: 1.15}
        '1.175': {model_error.link_mass_factor: 1.175}
        '1.2': {model_error.link_mass_factor: 1.2}
        '1.225': {model_error.link_mass_factor: 1.225}
        '1.25': {model_error.link_mass_factor: 1.25}
  - name: link_inertia                 # the links' inertias: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.link_inertia_factor: 0.75}
        '0.775': {model_error.link_inertia_factor: 0.775}
        '0.8': {model_error.link_inertia_factor: 0.8}
        '0.825': {model_error.link_inertia_factor: 0.825}
        '0.85': {model_error.link_inertia_factor: 0.85}
        '0.875': {model_error.link_inertia_factor: 0.875}
        '0.9': {model_error.link_inertia_factor: 0.9}
        '0.925': {model_error.link_inertia_factor: 0.925}
        '0.95': {model_error.link_inertia_factor: 0.95}
        '0.975': {model_error.link_inertia_factor: 0.975}
        '1': {model_error.link_inertia_factor: 1}
        '1.025': {model_error.link_inertia_factor: 1.025}
        '1.05': {model_error.link_inertia_factor: 1.05}
        '1.075': {model_error.link_inertia_factor: 1.075}
        '1.1': {model_error.link_inertia_factor: 1.1}
        '1.125': {model_error.link_inertia_factor: 1.125}
        '1.15': {model_error.link_inertia_factor: 1.15}
        '1.175': {model_error.link_inertia_factor: 1.175}
        '1.2': {model_error.link_inertia_factor: 1.2}
        '1.225': {model_error.link_inertia_factor: 1.225}
        '1.25': {model_error.link_inertia_factor: 1.25}
  - name: motor_inertia                 # the motors' inertias: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.motor_inertia_factor: 0.75}
        '0.775': {model_error.motor_inertia_factor: 0.775}
        '0.8': {model_error.motor_inertia_factor: 0.8}
        '0.825': {model_error.motor_inertia_factor: 0.825}
        '0.85': {model_error.motor_inertia_factor: 0.85}
        '0.875': {model_error.motor_inertia_factor: 0.875}
        '0.9': {model_error.motor_inertia_factor: 0.9}
        '0.925': {model_error.motor_inertia_factor: 0.925}
        '0.95': {model_error.motor_inertia_factor: 0.95}
        '0.975': {model_error.motor_inertia_factor: 0.975}
        '1': {model_error.motor_inertia_factor: 1}
        '1.025': {model_error.motor_inertia_factor: 1.025}
        '1.05': {model_error.motor_inertia_factor: 1.05}
        '1.075': {model_error.motor_inertia_factor: 1.075}
        '1.1': {model_error.motor_inertia_factor: 1.1}
        '1.125': {model_error.motor_inertia_factor: 1.125}
        '1.15': {model_error.motor_inertia_factor: 1.15}
        '1.175': {model_error.motor_inertia_factor: 1.175}
        '1.2': {model_error.motor_inertia_factor: 1.2}
        '1.225': {model_error.motor_inertia_factor: 1.225}
        '1.25': {model_error.motor_inertia_factor: 1.25}
  - name: cable_stiffness                 # the cables' stiffness: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.cable_stiffness_factor: 0.75}
        '0.775': {model_error.cable_stiffness_factor: 0.775}
        '0.8': {model_error.cable_stiffness_factor: 0.8}
        '0.825': {model_error.cable_stiffness_factor: 0.825}
        '0.85': {model_error.cable_stiffness_factor: 0.85}
        '0.875': {model_error.cable_stiffness_factor: 0.875}
        '0.9': {model_error.cable_stiffness_factor: 0.9}
        '0.925': {model_error.cable_stiffness_factor: 0.925}
        '0.95': {model_error.cable_stiffness_factor: 0.95}
        '0.975': {model_error.cable_stiffness_factor: 0.975}
        '1': {model_error.cable_stiffness_factor: 1}
        '1.025': {model_error.cable_stiffness_factor: 1.025}
        '1.05': {model_error.cable_stiffness_factor: 1.05}
        '1.075': {model_error.cable_stiffness_factor: 1.075}
        '1.1': {model_error.cable_stiffness_factor: 1.1}
        '1.125': {model_error.cable_stiffness_factor: 1.125}
        '1.15': {model_error.cable_stiffness_factor: 1.15}
        '1.175': {model_error.cable_stiffness_factor: 1.175}
        '1.2': {model_error.cable_stiffness_factor: 1.2}
        '1.225': {model_error.cable_stiffness_factor: 1.225}
        '1.25': {model_error.cable_stiffness_factor: 1.25}
  - name: cable_damping                 # the cables' damping: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.cable_damping_factor: 0.75}
        '0.775': {model_error.cable_damping_factor: 0.775}
        '0.8': {model_error.cable_damping_factor: 0.8}
        '0.825': {model_error.cable_damping_factor: 0.825}
        '0.85': {model_error.cable_damping_factor: 0.85}
        '0.875': {model_error.cable_damping_factor: 0.875}
        '0.9': {model_error.cable_damping_factor: 0.9}
        '0.925': {model_error.cable_damping_factor: 0.925}
        '0.95': {model_error.cable_damping_factor: 0.95}
        '0.975': {model_error.cable_damping_factor: 0.975}
        '1': {model_error.cable_damping_factor: 1}
        '1.025': {model_error.cable_damping_factor: 1.025}
        '1.05': {model_error.cable_damping_factor: 1.05}
        '1.075': {model_error.cable_damping_factor: 1.075}
        '1.1': {model_error.cable_damping_factor: 1.1}
        '1.125': {model_error.cable_damping_factor: 1.125}
        '1.15': {model_error.cable_damping_factor: 1.15}
        '1.175': {model_error.cable_damping_factor: 1.175}
        '1.2': {model_error.cable_damping_factor: 1.2}
        '1.225': {model_error.cable_damping_factor: 1.225}
        '1.25': {model_error.cable_damping_factor: 1.25}
  - name: target_stiffness                 # the target's tether stiffness: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.target_stiffness_factor: 0.75}
        '0.775': {model_error.target_stiffness_factor: 0.775}
        '0.8': {model_error.target_stiffness_factor: 0.8}
        '0.825': {model_error.target_stiffness_factor: 0.825}
        '0.85': {model_error.target_stiffness_factor: 0.85}
        '0.875': {model_error.target_stiffness_factor: 0.875}
        '0.9': {model_error.target_stiffness_factor: 0.9}
        '0.925': {model_error.target_stiffness_factor: 0.925}
        '0.95': {model_error.target_stiffness_factor: 0.95}
        '0.975': {model_error.target_stiffness_factor: 0.975}
        '1': {model_error.target_stiffness_factor: 1}
        '1.025': {model_error.target_stiffness_factor: 1.025}
        '1.05': {model_error.target_stiffness_factor: 1.05}
        '1.075': {model_error.target_stiffness_factor: 1.075}
        '1.1': {model_error.target_stiffness_factor: 1.1}
        '1.125': {model_error.target_stiffness_factor: 1.125}
        '1.15': {model_error.target_stiffness_factor: 1.15}
        '1.175': {model_error.target_stiffness_factor: 1.175}
        '1.2': {model_error.target_stiffness_factor: 1.2}
        '1.225': {model_error.target_stiffness_factor: 1.225}
        '1.25': {model_error.target_stiffness_factor: 1.25}
  - name: torque_constant                 # the motors' torque constants: true / nominal
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      factor:
        '0.75': {model_error.torque_constant_factor: 0.75}
        '0.775': {model_error.torque_constant_factor: 0.775}
        '0.8': {model_error.torque_constant_factor: 0.8}
        '0.825': {model_error.torque_constant_factor: 0.825}
        '0.85': {model_error.torque_constant_factor: 0.85}
        '0.875': {model_error.torque_constant_factor: 0.875}
        '0.9': {model_error.torque_constant_factor: 0.9}
        '0.925': {model_error.torque_constant_factor: 0.925}
        '0.95': {model_error.torque_constant_factor: 0.95}
        '0.975': {model_error.torque_constant_factor: 0.975}
        '1': {model_error.torque_constant_factor: 1}
        '1.025': {model_error.torque_constant_factor: 1.025}
        '1.05': {model_error.torque_constant_factor: 1.05}
        '1.075': {model_error.torque_constant_factor: 1.075}
        '1.1': {model_error.torque_constant_factor: 1.1}
        '1.125': {model_error.torque_constant_factor: 1.125}
        '1.15': {model_error.torque_constant_factor: 1.15}
        '1.175': {model_error.torque_constant_factor: 1.175}
        '1.2': {model_error.torque_constant_factor: 1.2}
        '1.225': {model_error.torque_constant_factor: 1.225}
        '1.25': {model_error.torque_constant_factor: 1.25}
  - name: sensing              # the realistic sensing, its noises and bias scaled
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      noise:
        0.5x: {sensing.joint_encoder_bits: 14, sensing.motor_encoder_bits: 14, sensing.velocity_cutoff: 100.0,
               sensing.joint_encoder_noise: 5.0e-05, sensing.motor_encoder_noise: 5.0e-05,
               sensing.force_noise: [0.005, 0.005], sensing.force_bias: [0.025, 0.025],
               sensing.accel_noise: [0.005, 0.005]}
        1x: {sensing.joint_encoder_bits: 14, sensing.motor_encoder_bits: 14, sensing.velocity_cutoff: 100.0,
               sensing.joint_encoder_noise: 0.0001, sensing.motor_encoder_noise: 0.0001,
               sensing.force_noise: [0.01, 0.01], sensing.force_bias: [0.05, 0.05],
               sensing.accel_noise: [0.01, 0.01]}
        2x: {sensing.joint_encoder_bits: 14, sensing.motor_encoder_bits: 14, sensing.velocity_cutoff: 100.0,
               sensing.joint_encoder_noise: 0.0002, sensing.motor_encoder_noise: 0.0002,
               sensing.force_noise: [0.02, 0.02], sensing.force_bias: [0.1, 0.1],
               sensing.accel_noise: [0.02, 0.02]}
        4x: {sensing.joint_encoder_bits: 14, sensing.motor_encoder_bits: 14, sensing.velocity_cutoff: 100.0,
               sensing.joint_encoder_noise: 0.0004, sensing.motor_encoder_noise: 0.0004,
               sensing.force_noise: [0.04, 0.04], sensing.force_bias: [0.2, 0.2],
               sensing.accel_noise: [0.04, 0.04]}
  - name: delay                # transport delay of the torque command, ticks of 1 ms
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      ticks:
        '0': {actuation.delay: 0}
        '1': {actuation.delay: 1}
        '2': {actuation.delay: 2}
        '3': {actuation.delay: 3}
        '5': {actuation.delay: 5}
        '8': {actuation.delay: 8}
        '12': {actuation.delay: 12}
        '20': {actuation.delay: 20}
        '30': {actuation.delay: 30}
        '40': {actuation.delay: 40}
  - name: map
    cases: [case2]
    seeds: {first: 2000, count: 10}
    sweep:
      level:                   # multiples of the nominal 1.0 N and 0.5 m/s^2 RMS
        0.3x: {disturbance.force_amplitude: [0.3, 0.3], disturbance.base_accel_amplitude: [0.15, 0.15]}
        1x: {}
        3x: {disturbance.force_amplitude: [3.0, 3.0], disturbance.base_accel_amplitude: [1.5, 1.5]}
      band:
        0.2-1 Hz: {disturbance.frequency_min: 0.2, disturbance.frequency_max: 1.0}
        1-5 Hz: {disturbance.frequency_min: 1.0, disturbance.frequency_max: 5.0}
        5-20 Hz: {disturbance.frequency_min: 5.0, disturbance.frequency_max: 20.0}
  # The coupled family: hover (the arm holds Case 1's home point: station keeping) and both
  # cases on the whole aircraft (engine uam: the quadrotor, its PX4-style flight controller,
  # Dryden wind), without wind and in light (W_20 = 15 kt = 7.7 m/s, mean
  # 5 m/s along x) and moderate (30 kt = 15.4 m/s, mean 10 m/s) turbulence, the reference held
  # in the arm's frame B as in the paper, and (the _world scenarios) held in the world, mapped
  # into B at each tick from the odometry (reference.frame: world). Nominal sensing; the
  # hovering plant's cases are the nominal scenario above. Six seeds a cell: a coupled run is a
  # Python loop around MuJoCo (a few times real time), and the whole benchmark stays within 20 min.
  - name: aircraft
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
  - name: aircraft_light_wind
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {wind.speed_20ft: 7.7, wind.mean: [5.0, 0.0, 0.0]}
  - name: aircraft_moderate_wind
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {wind.speed_20ft: 15.4, wind.mean: [10.0, 0.0, 0.0]}
  - name: aircraft_world
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {reference.frame: world}
  - name: aircraft_light_wind_world
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {reference.frame: world, wind.speed_20ft: 7.7, wind.mean: [5.0, 0.0, 0.0]}
  - name: aircraft_moderate_wind_world
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {reference.frame: world, wind.speed_20ft: 15.4, wind.mean: [10.0, 0.0, 0.0]}
  # The band-limited compensation: the world-frame reference mapped at the odometry's pose
  # low-passed with tau = 1 s (about 1 / MPC_XY_P, the position loop's time constant; the
  # attitude loop's is 1 / MC_PITCH_P = 0.15 s): the arm takes out the vehicle's drift, not its
  # attitude motion (docs/decisions.md §37).
  - name: aircraft_world_lowpass
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {reference.frame: world, reference.compensation_time_constant: 1.0}
  - name: aircraft_light_wind_world_lowpass
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {reference.frame: world, reference.compensation_time_constant: 1.0,
                wind.speed_20ft: 7.7, wind.mean: [5.0, 0.0, 0.0]}
  - name: aircraft_moderate_wind_world_lowpass
    engine: uam
    cases: [hover, case1, case2]
    seeds: {first: 2000, count: 6}
    overrides: {reference.frame: world, reference.compensation_time_constant: 1.0,
                wind.speed_20ft: 15.4, wind.mean: [10.0, 0.0, 0.0]}
