# van_der_pol has two states
/**:
  ros__parameters:
    plant:
      model: van_der_pol
      initial_state: [0.0, 0.0, 0.0]
