# koopman.gate_margin must be positive (0 would refuse every refit)
/**:
  ros__parameters:
    koopman:
      gate_margin: 0.0
