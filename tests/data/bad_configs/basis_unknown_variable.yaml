# x3 is not a van_der_pol state
/**:
  ros__parameters:
    koopman:
      basis: ["x1", "x2", "x3^2"]
