# Paper Example 1: Van der Pol oscillator, y = x1 tracks pi/8 sin(t) + pi/6.
# ROS 2 params file: the same file drives `knr sim`, `knr controller` and `knr plant`.
/**:
  ros__parameters:
    plant:
      model: van_der_pol          # x1' = x2, x2' = -x1 + mu (1 - x1^2) x2 + u1
      params: {mu: 1.0}
      initial_state: [0.0, 0.0]
      rate_hz: 100.0
      substeps: 4                 # RK4 sub-steps per period of the simulated plant
    controller:
      rate_hz: 100.0              # dt = 0.01 s
      horizon_s: 0.15             # T
      alpha: 20.0
      outputs: ["x1"]
      reference: ["pi/8*sin(t) + pi/6"]
      u_min: [-100.0]   # wide enough never to saturate here: the paper has no input limits
      u_max: [100.0]
      state_timeout_s: 0.5
      nr_derivative: finite_difference   # paper: FDM for Ex. 1
      # with `state_filter: kalman` (off here: this plant is noise-free); x1' = x2 is kinematics,
      # so the model's x1 row errs less (measured: README "Measurement noise")
      filter_process_std: [3.0e-4, 1.0e-3]
    koopman:
      basis: ["x1", "x2", "x1^2", "x1^2*x2"]   # the paper's basis
      ridge: 1.0e-8
      # the recursive learner's memory: short, so the lifted model is a local one, fitted to
      # where the plant is now; for this noise-free plant (with measurement noise keep the
      # default 20 s: README "When the plant changes", "Memory")
      rls_memory_s: 0.5
      rls_trace_max: 1.0e5      # a weak floor: 0.5 s of data must outweigh it
      window_s: 20.0
      refit_period_s: 1.0
      explore_mode: free
      explore_s: 20.0
      explore_u_min: [-5.0]
      explore_u_max: [5.0]
      trials: 10                  # Ns
      trial_s: 2.0                # Ts
      trial_x_min: [-1.0, -1.0]
      trial_x_max: [1.0, 1.0]
    sim:
      tf_s: 20.0
      runs: 10
      seed: 1
