# basis must start with x1, x2 in order
/**:
  ros__parameters:
    koopman:
      basis: ["x2", "x1", "x1^2"]
