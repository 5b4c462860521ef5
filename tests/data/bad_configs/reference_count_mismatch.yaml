# one output, two references
/**:
  ros__parameters:
    controller:
      outputs: ["x1"]
      reference: ["sin(t)", "cos(t)"]
