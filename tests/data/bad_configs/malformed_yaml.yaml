/**:
  ros__parameters:
    plant:
      model: [van_der_pol
