/**:
  ros__parameters:
    controller:
      u_max: [1.0, "big"]
