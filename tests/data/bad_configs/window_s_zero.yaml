# koopman.window_s must be positive
/**:
  ros__parameters:
    koopman:
      window_s: 0.0
