/**:
  ros__parameters:
    koopman:
      basis: ["x1", "x2", "sinh(x1)"]
