/**:
  ros__parameters:
    plant:
      rate_hz: 0
