# Fair tuning as a study: `uam-study config/study_tune.yaml --out results/tune`.
# Every controller: the same 128 scrambled-Sobol points over log ranges of its gains (the
# spaces of bench/tune_gains.py, plus the boundary layer of the sliding-mode controllers), each on Case 2 with training seeds 1000-1011; objective:
# mean (RMSE x + RMSE z)/2, infeasible above 1 % saturation or 150 N/s of control effort
# (total variation of u per second). The tuned gains go to results/tune/profile_tuned.yaml
# (`uam-case --profile results/tune/profile_tuned.yaml`); the study then judges them on the
# held-out seeds 0-29. Format: uam_sim/study.py, uam_sim/study_tune.py.
name: tune
description: >
  Re-tuning of the three controllers with one budget, sampler and objective, judged on
  held-out seeds.
profile: tuned
cases: [case2]
controllers: [fontsm_dob, fontsm, pd_leso]
seeds: {first: 0, count: 30}
duration: null
scenarios:
  - name: nominal
tune:
  budget: 128
  seeds: {first: 1000, count: 12}
  scenarios: [nominal]
  cases: [case2]
  max_saturation: 0.01
  max_effort: 150.0
  # The sliding-mode controllers' spaces add the boundary layer phi (sign(s) -> sat(s/phi)),
  # the standard remedy for chattering: under the effort limit, sign(s) alone leaves 2 and 5
  # of 32 points feasible (docs/decisions.md §19). The other ranges are bench/tune_gains.py's.
  spaces:
    fontsm:
      controller.fontsm.k: [3.0, 300.0]
      controller.fontsm.eta: [0.3, 30.0]
      controller.fontsm.h: [10.0, 1000.0]
      controller.fontsm.boundary_layer: [1.0e-4, 1.0e-1]
    fontsm_dob:
      controller.fontsm_dob.k: [3.0, 300.0]
      controller.fontsm_dob.eta: [0.3, 30.0]
      controller.fontsm_dob.h: [10.0, 1000.0]
      controller.dob.gain: [20.0, 600.0]
      controller.fontsm_dob.boundary_layer: [1.0e-4, 1.0e-1]
