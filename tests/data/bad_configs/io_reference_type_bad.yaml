/**:
  ros__parameters:
    io:
      reference:
        type: trajectory_msgs/msg/JointTrajectroy
