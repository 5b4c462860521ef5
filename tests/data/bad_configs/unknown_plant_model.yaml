/**:
  ros__parameters:
    plant:
      model: lorenz
