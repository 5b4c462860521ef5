/**:
  ros__parameters:
    koopman:
      ridge: -1.0e-8
