/**:
  ros__parameters:
    koopman:
      variant: euler
