# "t" is the time variable
/**:
  ros__parameters:
    plant:
      model: ode
      states: [x, t]
      inputs: [u]
      dynamics: ["t", "u"]
