/**:
  ros__parameters:
    controller:
      alpha: "fast"
