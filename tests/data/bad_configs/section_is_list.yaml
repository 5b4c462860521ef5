/**:
  ros__parameters:
    controller: [1, 2]
