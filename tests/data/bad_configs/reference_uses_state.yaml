# references are functions of t only
/**:
  ros__parameters:
    controller:
      reference: ["x1 + sin(t)"]
