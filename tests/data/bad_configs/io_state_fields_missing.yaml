/**:
  ros__parameters:
    io:
      state:
        type: sensor_msgs/msg/JointState
