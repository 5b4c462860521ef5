/**:
  ros__parameters:
    plant:
      initial_state: [0.0, .nan]
