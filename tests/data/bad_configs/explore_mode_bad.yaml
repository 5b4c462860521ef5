/**:
  ros__parameters:
    koopman:
      explore_mode: random
