# van_der_pol has only mu
/**:
  ros__parameters:
    plant:
      model: van_der_pol
      params: {mu: 1.0, nu: 2.0}
