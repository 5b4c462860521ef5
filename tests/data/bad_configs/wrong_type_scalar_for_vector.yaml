/**:
  ros__parameters:
    controller:
      u_min: -5.0
