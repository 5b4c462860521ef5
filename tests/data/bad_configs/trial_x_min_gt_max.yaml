/**:
  ros__parameters:
    koopman:
      trial_x_min: [-1.0, 2.0]
      trial_x_max: [1.0, 1.0]
