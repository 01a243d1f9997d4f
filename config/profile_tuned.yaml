# Placeholder until bench/tune_gains.py has been run; overwritten by it.
/**:
  ros__parameters:
    controller: {}
