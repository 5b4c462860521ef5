# two states, one dynamics expression
/**:
  ros__parameters:
    plant:
      model: ode
      states: [p, v]
      inputs: [f]
      dynamics: ["v"]
