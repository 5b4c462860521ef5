/**:
  ros__parameters:
    io:
      command:
        type: geometry_msgs/msg/Twist
        fields: [linear.x, angular.z]
