# Paper Example 2 (overhead crane), y = theta tracks sin(0.1 t), with an input-dependent basis.
/**:
  ros__parameters:
    plant:
      model: overhead_crane
      params: {M: 6.5, m: 0.5, l: 0.75, g: 9.81}
      initial_state: [0.0, 0.0, 0.0, 0.0]
      rate_hz: 100.0
      substeps: 4
    controller:
      rate_hz: 100.0
      horizon_s: 0.15
      alpha: 20.0
      outputs: ["theta"]
      reference: ["sin(0.1*t)"]
      u_min: [-500.0]
      u_max: [500.0]
      nr_derivative: finite_difference
    koopman:
      # the paper's basis plus F*cos(theta) (the force enters thetadot through cos(theta))
      # and the two couplings of the trolley acceleration: gravity sin*cos and centripetal thetadot^2 sin
      basis: ["x", "xdot", "theta", "thetadot", "sin(theta)", "cos(theta)", "F*cos(theta)", "sin(theta)*cos(theta)", "thetadot^2*sin(theta)"]
      ridge: 1.0e-8
      # the recursive learner's memory: short, so the lifted model is a local one, fitted to
      # where the plant is now; for this noise-free plant (with measurement noise keep the
      # default 20 s: README "When the plant changes", "Memory")
      rls_memory_s: 0.5
      rls_trace_max: 1.0e5      # a weak floor: 0.5 s of data must outweigh it
      explore_mode: trials
      explore_u_min: [-150.0]
      explore_u_max: [50.0]
      trials: 10
      trial_s: 2.0
      # the closed loop runs the trolley to about -1400 m and -190 m/s while theta follows sin(0.1 t)
      trial_x_min: [-1500.0, -200.0, -0.2, -0.5]
      trial_x_max: [100.0, 20.0, 1.2, 0.5]
    sim:
      tf_s: 20.0
      runs: 10
      seed: 1
