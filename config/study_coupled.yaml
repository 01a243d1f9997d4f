# The coupled family: every controller on the hovering arm and on the whole aircraft (engine uam:
# the quadrotor, its flight controller, Dryden wind), in the three cases (hover: the arm holds
# its start point; Case 1; Case 2), without wind and at two wind levels. `uam-study config/study_coupled.yaml --out results/coupled --doc docs/study_coupled.md`.
# Wind levels: MIL-F-8785C's low-altitude turbulence, W_20 = 15 kt (light) and 30 kt
# (moderate), with a mean wind of 5 and 10 m/s along x (turbulence alone barely moves this
# vehicle: sigma = 0.1 W_20). The reference is held in the arm's
# body frame, as in the paper (the world-frame one is compared in config/bench_robustness.yaml).
name: coupled
description: >
  Every built-in controller in hover (station keeping at Case 1's home point), Case 1 and Case 2,
  on the hovering arm (the paper's plant) and on the whole aircraft (engine uam) without wind, in
  light and in moderate turbulence; 10 seeds each, seeds 4000-4009 (disjoint from the published
  studies', the tuning's and the benchmark's).
profile: tuned
cases: [hover, case1, case2]
controllers: [fontsm_dob, fontsm, pd_leso, computed_torque, computed_torque_dob, super_twisting]
seeds: {first: 4000, count: 10}
duration: null
scenarios:
  - name: hovering_arm               # the paper's plant: a fixed base, the hover acceleration injected
  - name: aircraft
    engine: uam
  - name: aircraft_light_wind        # W_20 = 15 kt = 7.7 m/s, mean 5 m/s along x
    engine: uam
    overrides:
      wind.speed_20ft: 7.7
      wind.mean: [5.0, 0.0, 0.0]
  - name: aircraft_moderate_wind     # W_20 = 30 kt = 15.4 m/s, mean 10 m/s along x
    engine: uam
    overrides:
      wind.speed_20ft: 15.4
      wind.mean: [10.0, 0.0, 0.0]
