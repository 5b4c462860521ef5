# overhead_crane has four states
/**:
  ros__parameters:
    plant:
      model: overhead_crane
    koopman:
      trial_x_min: [-1.0, -1.0]
