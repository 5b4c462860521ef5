# missing ")"
/**:
  ros__parameters:
    controller:
      reference: ["pi/8*sin(t + pi/6"]
