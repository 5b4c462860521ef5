# states are fixed for built-in models
/**:
  ros__parameters:
    plant:
      model: diff_drive
      states: [a, b, c]
