# Fair tuning as a study: `uam-study config/study_tune.yaml --out results/tune --doc docs/study_tune.md`.
# Every controller: the same 128 scrambled-Sobol points over log ranges of its gains (its registry
# entry's space; the sliding-mode controllers' here, with the boundary layer), each on Case 2 with
# the training seeds 1000-1011; objective: mean (RMSE x + RMSE z)/2; infeasible: a failed run or
# more than 1 % of ticks saturated. No effort limit: the report gives each controller's
# error-effort Pareto front instead (docs/decisions.md section 33). The 5 best points of each are
# run again on the validation seeds 1100-1129 and the best there is chosen; the tuned profile is
# judged on the test seeds 3000-3029. Training, validation and test seeds are disjoint, and none
# is a seed of the published studies (0-99) or of the benchmark (2000-2019). The tuned gains go
# to results/tune/profile_tuned.yaml; config/profile_fair.yaml is a copy of it.
name: tune
description: >
  Fair re-tuning of every built-in controller with one budget, sampler, objective and
  saturation limit, chosen on validation seeds and judged on test seeds, with each
  controller's error-effort Pareto front and budget curve.
profile: tuned
cases: [case2]
controllers: [fontsm_dob, fontsm, pd_leso, computed_torque, computed_torque_dob, super_twisting]
seeds: {first: 3000, count: 30}
duration: null
# the tuning's saturation limit also at evaluation (the test seeds): more than 1 % of ticks fails a run
saturation_failure: 0.01
scenarios:
  - name: nominal
tune:
  budget: 128
  seeds: {first: 1000, count: 12}
  validation: {seeds: {first: 1100, count: 30}, top: 5}
  scenarios: [nominal]
  cases: [case2]
  max_saturation: 0.01
  max_effort: null
  # The sliding-mode controllers' spaces add the boundary layer phi (sign(s) -> sat(s/phi)),
  # the standard remedy for chattering (docs/decisions.md §19). h and eta reach a decade lower
  # than bench/tune_gains.py's ranges: with the earlier floors (10 and 0.3) the optima sat at
  # them (h = 12.7, eta = 0.43); the boundary layer reaches 1 m/s (at 0.1, FONTSM-DOB's sat at 0.09).
  spaces:
    fontsm:
      controller.fontsm.k: [3.0, 300.0]
      controller.fontsm.eta: [0.03, 30.0]
      controller.fontsm.h: [1.0, 1000.0]
      controller.fontsm.boundary_layer: [1.0e-4, 1.0]
    fontsm_dob:
      controller.fontsm_dob.k: [3.0, 300.0]
      controller.fontsm_dob.eta: [0.03, 30.0]
      controller.fontsm_dob.h: [1.0, 1000.0]
      controller.dob.gain: [20.0, 600.0]
      controller.fontsm_dob.boundary_layer: [1.0e-4, 1.0]
