/**:
  ros__parameters:
    controller:
      outputs: ["x1 * * x2"]
