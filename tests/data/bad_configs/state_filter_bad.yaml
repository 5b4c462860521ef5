# controller.state_filter is none or kalman
/**:
  ros__parameters:
    controller:
      state_filter: ekf
