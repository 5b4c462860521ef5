/**:
  ros__parameters:
    plant:
      input_gain: [.nan]
