/**:
  ros__parameters:
    sim:
      seed: -3
