/**:
  ros__parameters:
    controller:
      nr_derivative: analytic
