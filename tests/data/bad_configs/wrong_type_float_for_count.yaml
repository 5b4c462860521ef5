/**:
  ros__parameters:
    sim:
      runs: 2.5
