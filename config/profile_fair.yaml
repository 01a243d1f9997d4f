# Fair-tuned gain profile (--profile fair), written by uam-study config/study_tune.yaml (uam_sim/study/tune.py);
# regenerate with make study (or uam-study config/study_tune.yaml --out results/tune and copy results/tune/profile_tuned.yaml here).
# Not the default (config/profile_tuned.yaml is): docs/decisions.md sections 19 and 33 say why and what it changes.
# Gain profile written by uam-study (uam_sim/study_tune.py); do not edit by hand.
# Study spec config/study_tune.yaml, base profile tuned.
# 128 scrambled-Sobol points (seed 0, log ranges) per controller, each on scenarios nominal, cases case2,
# training seeds 1000..1011 (12); objective: mean (RMSE x + RMSE z)/2 of Xr - X;
# infeasible: a failed run, saturation > 1.00% of ticks (no effort limit).
# chosen: the best on validation seeds 1100..1129 (30) of the 5 best training points.
#   fontsm_dob: objective 3.728 um, 84/128 feasible
#   fontsm: objective 10.600 um, 95/128 feasible
#   pd_leso: objective 10.428 um, 110/128 feasible
#   computed_torque: objective 245.985 um, 98/128 feasible
#   computed_torque_dob: objective 40.400 um, 87/128 feasible
#   super_twisting: objective 14.382 um, 59/128 feasible
/**:
  ros__parameters:
    controller:
      computed_torque:
        omega: [280.558, 280.558]
        zeta: [1.0, 1.0]
      computed_torque_dob:
        omega: [150.672, 150.672]
        zeta: [1.0, 1.0]
      dob:
        form: auxiliary
        gain: [291.242, 291.242]
      fontsm:
        beta: [0.5, 0.5]
        boundary_layer: [0.130171, 0.130171]
        eta: [1.23548, 1.23548]
        fractional_derivative: caputo
        fractional_difference: backward
        h: [411.384, 411.384]
        k: [44.8313, 44.8313]
        r: [0.5, 0.5]
      fontsm_dob:
        beta: [0.5, 0.5]
        boundary_layer: [0.0625437, 0.0625437]
        eta: [9.33459, 9.33459]
        fractional_derivative: caputo
        fractional_difference: backward
        h: [14.3307, 14.3307]
        k: [27.4136, 27.4136]
        r: [0.5, 0.5]
      nullspace:
        damping: [0.05, 0.05, 0.05]
        stiffness: [0.5, 0.5, 0.5]
      pd_leso:
        omega_c: [554.999, 554.999]
        omega_o: [464.421, 464.421]
      super_twisting:
        k1: [35.6887, 35.6887]
        k2: [933.787, 933.787]
        lam: [199.409, 199.409]
