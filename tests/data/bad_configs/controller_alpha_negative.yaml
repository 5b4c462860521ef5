/**:
  ros__parameters:
    controller:
      alpha: -20.0
