# Paper Example 3: differentially driven car, (x, y) tracks a piecewise path.
/**:
  ros__parameters:
    plant:
      model: diff_drive           # x' = rho/2 cos(theta)(wL + wR), y' = rho/2 sin(theta)(wL + wR), theta' = rho/D (wR - wL)
      params: {rho: 0.1, D: 0.4}
      initial_state: [0.0, 3.0, 0.0]
      rate_hz: 100.0
      substeps: 4
    controller:
      rate_hz: 100.0
      horizon_s: 0.5
      alpha: 20.0
      outputs: ["x", "y"]
      reference:
        - "if(t < 5, -0.0001*t^3 + 0.25*t, 5*sin(0.05*t))"
        - "if(t < 5, 0.0475*t^3 - 0.3601*t^2 + 0.3*t + 3, 3*sin(0.1*t))"
      u_min: [-20.0, -20.0]
      u_max: [20.0, 20.0]
      nr_derivative: sensitivity  # paper: method 2 for Ex. 3
    koopman:
      basis: ["x", "y", "theta", "wL*sin(theta)", "wL*cos(theta)", "wR*sin(theta)", "wR*cos(theta)"]
      ridge: 1.0e-8
      # the recursive learner's memory stays at its default (20 s), unlike the other examples:
      # a 0.5 s memory gained 10% here in process and, over DDS with four pairs at once, put
      # two of eight seeds above the offline figure (README "Memory")
      explore_mode: trials
      # forward-biased wheel speeds: a symmetric box gives a model with no steering authority
      # (closed-loop speeds are 0-5 rad/s after the first seconds; [-2, 8] gives 5.8e-5, [0, 6] 2.9e-5)
      explore_u_min: [0.0, 0.0]
      explore_u_max: [6.0, 6.0]
      trials: 10
      trial_s: 2.0
      trial_x_min: [-6.0, -4.0, -3.14159]
      trial_x_max: [6.0, 4.0, 3.14159]
    sim:
      tf_s: 130.6637
      runs: 10
      seed: 1
