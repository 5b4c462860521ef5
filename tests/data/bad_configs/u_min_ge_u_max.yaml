/**:
  ros__parameters:
    controller:
      u_min: [5.0]
      u_max: [5.0]
