# The published study: `make study` (uam-study config/study_paper.yaml --out results/study
# --doc docs/study.md). Format: uam_sim/study.py. Its report is docs/study.md.
#
# PLACEHOLDERS: the sensing, model_error and actuation keys below are the names this spec
# expects from issue 11 item 1 (config/uam.yaml sections sensing.*, model_error.*,
# actuation.*), not yet on main: until they land, uam-study refuses this spec with one line
# naming the first unknown key. Switch them to the real keys when they land (`uam-study
# config/study_paper.yaml --check` validates without running).
name: paper
description: >
  The paper's comparison (FONTSM-DOB against FONTSM and PD-LESO) over 100 disturbance seeds
  per cell, with the measurement, model and actuation impairments of issue 11 one at a time and
  all together, both cases, the tuned profile; and a map of which controller wins over
  disturbance level x band (Case 2, 20 seeds per cell).
profile: tuned
cases: [case1, case2]
controllers: [fontsm_dob, fontsm, pd_leso]
seeds: {first: 0, count: 100}
duration: null                 # the cases' own 5 s
scenarios:
  - name: nominal
  - name: sensing              # PLACEHOLDER keys: a 14-bit encoder, a small F/T sensor
    overrides:
      sensing.enabled: true
  - name: model_error          # PLACEHOLDER keys: relative parameter errors drawn per seed
    overrides:
      model_error.enabled: true
  - name: delay                # PLACEHOLDER key: one tick of actuation delay
    overrides:
      actuation.delay_ticks: 1
  - name: realistic            # all of the above together
    overrides:
      sensing.enabled: true
      model_error.enabled: true
      actuation.delay_ticks: 1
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
