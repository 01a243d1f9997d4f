# Fair-tuned gain profile (--profile fair), written by uam-study config/study_tune.yaml (uam_sim/study_tune.py);
# regenerate with: uam-study config/study_tune.yaml --out results/tune && cp results/tune/profile_tuned.yaml config/profile_fair.yaml
# Not the default (config/profile_tuned.yaml is): docs/decisions.md §19 and docs/study.md say why and what it changes.
# Gain profile written by uam-study (uam_sim/study_tune.py); do not edit by hand.
# Study spec config/study_tune.yaml, base profile tuned.
# 128 scrambled-Sobol points (seed 0, log ranges) per controller, each on scenarios nominal, cases case2,
# training seeds 1000..1011 (12); objective: mean (RMSE x + RMSE z)/2 of Xr - X;
# infeasible: a failed run, saturation > 1.00% of ticks, or effort (TV of u per second) > 150 N/s.
#   fontsm_dob: objective 18.155 um, 14/128 feasible
#   fontsm: objective 68.051 um, 32/128 feasible
#   pd_leso: objective 10.428 um, 105/128 feasible
/**:
  ros__parameters:
    controller:
      dob:
        form: auxiliary
        gain: [261.533, 261.533]
      fontsm:
        beta: [0.5, 0.5]
        boundary_layer: [0.049003, 0.049003]
        eta: [0.427607, 0.427607]
        fractional_derivative: caputo
        fractional_difference: backward
        h: [408.621, 408.621]
        k: [11.6334, 11.6334]
        r: [0.5, 0.5]
      fontsm_dob:
        beta: [0.5, 0.5]
        boundary_layer: [0.0204323, 0.0204323]
        eta: [4.42263, 4.42263]
        fractional_derivative: caputo
        fractional_difference: backward
        h: [12.7348, 12.7348]
        k: [14.1239, 14.1239]
        r: [0.5, 0.5]
      nullspace:
        damping: [0.05, 0.05, 0.05]
        stiffness: [0.5, 0.5, 0.5]
      pd_leso:
        omega_c: [554.999, 554.999]
        omega_o: [464.421, 464.421]
