# A small study (under a minute on 2 cores): `uam-study config/study_smoke.yaml --out results/study_smoke`.
# test/test_study.py runs it (with shorter settings) on a real 2-worker Dask cluster.
# Format: uam_sim/study.py. Disturbance keys only.
name: smoke
description: >
  Smoke study: Case 2, the three controllers, 3 seeds, 0.5 s runs; the nominal disturbance,
  a doubled one, and a 2 x 2 grid of disturbance level x band for the ranking map.
profile: tuned
cases: [case2]
controllers: [fontsm_dob, fontsm, pd_leso]
seeds: {first: 0, count: 3}
duration: 0.5
scenarios:
  - name: nominal
  - name: strong
    overrides:
      disturbance.force_amplitude: [2.0, 2.0]
      disturbance.base_accel_amplitude: [1.0, 1.0]
  - name: map
    sweep:
      level:
        1x: {}
        3x: {disturbance.force_amplitude: [3.0, 3.0], disturbance.base_accel_amplitude: [1.5, 1.5]}
      band:
        0.2-2 Hz: {disturbance.frequency_min: 0.2, disturbance.frequency_max: 2.0}
        2-10 Hz: {disturbance.frequency_min: 2.0, disturbance.frequency_max: 10.0}
