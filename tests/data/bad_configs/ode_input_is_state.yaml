/**:
  ros__parameters:
    plant:
      model: ode
      states: [x, v]
      inputs: [v]
      dynamics: ["v", "v"]
