# Tuned gain profile, written by bench/tune_gains.py (do not edit by hand; re-run it).
# Procedure: 48 Sobol points per controller over log ranges (bench/tune_gains.py SPACES),
# Case 2 in-process with the tuning disturbance seed 3024; objective = mean RMSE of Xr - X
# over x and z; runs with >1% torque saturation rejected. Result per controller:
#   fontsm: objective 0.01412 mm, 48 runs, 210 s wall
#   fontsm_dob: objective 0.00470 mm, 48 runs, 289 s wall
#   pd_leso: objective 0.01433 mm, 48 runs, 241 s wall
/**:
  ros__parameters:
    controller:
      fontsm:
        k: [31.0077, 31.0077]
        eta: [0.445492, 0.445492]
        h: [305.217, 305.217]
      fontsm_dob:
        k: [32.5254, 32.5254]
        eta: [0.350762, 0.350762]
        h: [200.742, 200.742]
      dob:
        gain: [90.3479, 90.3479]
      pd_leso:
        omega_c: [327.205, 327.205]
        omega_o: [640.633, 640.633]
