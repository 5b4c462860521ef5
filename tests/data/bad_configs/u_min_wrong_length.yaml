# van_der_pol has one input
/**:
  ros__parameters:
    controller:
      u_min: [-1.0, -2.0]
      u_max: [1.0]
