# van_der_pol has one input
/**:
  ros__parameters:
    plant:
      input_gain: [0.4, 1.0]
