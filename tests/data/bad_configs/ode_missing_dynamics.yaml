/**:
  ros__parameters:
    plant:
      model: ode
      states: [p, v]
      inputs: [f]
