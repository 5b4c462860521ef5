/**:
  ros__parameters:
    io:
      state:
        type: nav_msgs/msg/Odometry
        fields: [pose.pose.position.x, "yaw(pose.orientation)"]
