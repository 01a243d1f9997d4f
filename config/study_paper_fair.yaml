# The published study on the fair-tuned profile (config/profile_fair.yaml: every controller the
# same Sobol budget, chosen on validation seeds, no effort limit; config/study_tune.yaml, whose
# report with the Pareto fronts is docs/study_tune.md): `make study` runs it after
# config/study_paper.yaml; its report is docs/study_fair.md. Format: uam_sim/study/cli.py.
#
# The impairments are those of config/realistic.yaml (docs/decisions.md §18), one part at a
# time and all together.
name: paper_fair
description: >
  The paper's comparison (FONTSM-DOB against FONTSM and PD-LESO) over 100 disturbance seeds
  per cell, with the measurement, model and actuation impairments of config/realistic.yaml one
  at a time and all together, both cases, the fair-tuned profile (config/profile_fair.yaml:
  every controller tuned with the same Sobol budget and saturation limit on training seeds,
  chosen on validation seeds, by config/study_tune.yaml); and a map of which controller wins
  over disturbance level x band (Case 2, 20 seeds per cell).
profile: fair
cases: [case1, case2]
controllers: [fontsm_dob, fontsm, pd_leso]
seeds: {first: 0, count: 100}
duration: null                 # the cases' own 5 s
scenarios:
  - name: nominal
  - name: sensing              # 14-bit encoders, velocity differentiated at 100 Hz, F/T and accelerometer noise, F/T bias
    overrides:
      sensing.joint_encoder_bits: 14
      sensing.joint_encoder_noise: 1.0e-4
      sensing.motor_encoder_bits: 14
      sensing.motor_encoder_noise: 1.0e-4
      sensing.velocity_cutoff: 100.0
      sensing.force_noise: [0.01, 0.01]
      sensing.force_bias: [0.05, 0.05]
      sensing.accel_noise: [0.01, 0.01]
  - name: model_error          # +-10 % inertial, +-20 % compliance parameters, drawn per seed
    overrides:
      model_error.inertial: 0.10
      model_error.compliance: 0.20
  - name: delay                # one tick of actuation delay
    overrides:
      actuation.delay: 1
  - name: realistic            # all of the above together, and a 3 % torque-constant error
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
  - name: map
    cases: [case2]
    seeds: {first: 0, count: 20}
    sweep:
      level:                   # multiples of the nominal 1.0 N and 0.5 m/s^2 RMS
        0.3x: {disturbance.force_amplitude: [0.3, 0.3], disturbance.base_accel_amplitude: [0.15, 0.15]}
        1x: {}
        3x: {disturbance.force_amplitude: [3.0, 3.0], disturbance.base_accel_amplitude: [1.5, 1.5]}
      band:
        0.2-1 Hz: {disturbance.frequency_min: 0.2, disturbance.frequency_max: 1.0}
        1-5 Hz: {disturbance.frequency_min: 1.0, disturbance.frequency_max: 5.0}
        5-20 Hz: {disturbance.frequency_min: 5.0, disturbance.frequency_max: 20.0}
