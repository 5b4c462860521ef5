# koopman.gate_max_condition must be positive
/**:
  ros__parameters:
    koopman:
      gate_max_condition: -1.0e12
