/**:
  ros__parameters:
    koopman:
      basis: ["x1"]
