# Paper Example 2 with the paper's own basis [x, xdot, theta, thetadot, sin(theta), cos(theta)].
# Kept to report the gap: with a linear B this basis cannot represent the cos(theta)*F coupling
# near theta = 1 rad (README, "Reproducing the paper"). config/overhead_crane.yaml has the better basis.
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
      basis: ["x", "xdot", "theta", "thetadot", "sin(theta)", "cos(theta)"]
      ridge: 1.0e-8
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
