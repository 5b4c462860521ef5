# koopman.validation_s must be positive
/**:
  ros__parameters:
    koopman:
      validation_s: -2.0
