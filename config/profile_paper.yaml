# Table 2 of the paper, as published (hand-tuned by the authors on their own model).
# On this model these gains are not stable at 1 kHz (docs/decisions.md, "Gains"):
# the discrete reaching law s+ = (1 - h dt) s diverges for h dt > 2, and h dt = 5 here.
/**:
  ros__parameters:
    controller:
      fontsm:
        k: [800.0, 800.0]
        r: [0.5, 0.5]
        beta: [0.5, 0.5]
        eta: [1000.0, 1000.0]
        h: [5000.0, 5000.0]
      fontsm_dob:
        k: [1000.0, 1000.0]
        r: [0.5, 0.5]
        beta: [0.5, 0.5]
        eta: [1000.0, 1000.0]
        h: [5000.0, 5000.0]
      dob:
        gain: [200.0, 200.0]
      pd_leso:
        omega_o: [500.0, 500.0]
        omega_c: [800.0, 800.0]
