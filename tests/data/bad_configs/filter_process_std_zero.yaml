# a Kalman filter needs a positive process noise for every state
/**:
  ros__parameters:
    controller:
      state_filter: kalman
      filter_process_std: [1.0e-3, 0.0]
