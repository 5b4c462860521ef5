# "pi" is a constant
/**:
  ros__parameters:
    plant:
      model: ode
      states: [pi]
      inputs: [u]
      dynamics: ["u"]
