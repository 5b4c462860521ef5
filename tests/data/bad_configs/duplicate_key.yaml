/**:
  ros__parameters:
    controller:
      alpha: 20.0
      alpha: 10.0
