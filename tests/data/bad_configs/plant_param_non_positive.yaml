/**:
  ros__parameters:
    plant:
      model: overhead_crane
      params: {M: 6.5, m: 0.5, l: 0.0}
