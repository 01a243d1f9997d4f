# Tuned gain profile, written by bench/tune_gains.py (do not edit by hand; re-run it).
# Procedure: 48 Sobol points per controller over log ranges (bench/tune_gains.py SPACES),
# Case 2 in-process with the tuning disturbance seed 3024; objective = mean RMSE of Xr - X
# over x and z; runs with >1% torque saturation rejected. Result per controller:
#   fontsm_dob: objective 0.00470 mm, 48 runs, 23 s wall
#   fontsm: objective 0.01412 mm, 48 runs, 3 s wall
#   pd_leso: objective 0.01433 mm, 48 runs, 9 s wall
#   computed_torque: objective 0.27057 mm, 48 runs, 8 s wall
#   computed_torque_dob: objective 0.03387 mm, 48 runs, 3 s wall
#   super_twisting: objective 0.01355 mm, 48 runs, 10 s wall
/**:
  ros__parameters:
    controller:
      fontsm_dob:
        k: [32.5254, 32.5254]
        eta: [0.350762, 0.350762]
        h: [200.742, 200.742]
      dob:
        gain: [90.3479, 90.3479]
      fontsm:
        k: [31.0077, 31.0077]
        eta: [0.445492, 0.445492]
        h: [305.217, 305.217]
      pd_leso:
        omega_c: [327.205, 327.205]
        omega_o: [640.633, 640.633]
      computed_torque:
        omega: [263.977, 263.977]
      computed_torque_dob:
        omega: [214.811, 214.811]
      super_twisting:
        lam: [142.744, 142.744]
        k1: [29.462, 29.462]
        k2: [544.424, 544.424]
