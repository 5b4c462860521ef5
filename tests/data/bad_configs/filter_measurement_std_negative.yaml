# a noise std is never negative
/**:
  ros__parameters:
    controller:
      filter_measurement_std: [0.01, -0.01]
