# The car of Example 3 as a unicycle robot speaking a mobile base's own messages: the state is
# read from nav_msgs/Odometry on /odom, the command sent as geometry_msgs/Twist on /cmd_vel
# (forward speed v, turn rate w), as a ROS 2 mobile base driver (e.g. diff_drive_controller)
# publishes and takes them. (x, y) tracks the paper's piecewise path.
#
# Unlike diff_drive.yaml the robot cannot be reset between trials, so it explores freely from
# where it stands, in a small input box that keeps it near its start.
/**:
  ros__parameters:
    plant:
      model: ode
      states: [x, y, theta]
      inputs: [v, w]
      dynamics: ["v*cos(theta)", "v*sin(theta)", "w"]
      initial_state: [0.0, 3.0, 0.0]
      rate_hz: 100.0
      substeps: 4
    controller:
      rate_hz: 100.0
      horizon_s: 0.5
      alpha: 20.0
      outputs: ["x", "y"]
      reference:
        - "if(t < 5, -0.0001*t^3 + 0.25*t, 5*sin(0.05*t))"
        - "if(t < 5, 0.0475*t^3 - 0.3601*t^2 + 0.3*t + 3, 3*sin(0.1*t))"
      # exploration safety first: the speeds a base may be driven at
      u_min: [-1.0, -2.0]
      u_max: [1.0, 2.0]
      settle_s: 10.0
    koopman:
      # as diff_drive.yaml's wheel terms: v and w each along the heading (w*cos carries the steering),
      # and v*w along it: over the horizon a turn moves the robot sideways by about v*w*T^2/2, so
      # reversing (v < 0) flips the sign. Without them a model learnt driving forward steers the wrong
      # way when reversing (a Path test drifted off after 10 s of it in 4 of 7 runs).
      basis: ["x", "y", "theta", "v*cos(theta)", "v*sin(theta)", "w*cos(theta)", "w*sin(theta)", "v*w*cos(theta)", "v*w*sin(theta)"]
      ridge: 1.0e-8
      explore_mode: free
      explore_s: 15.0
      # forward-biased speeds, as diff_drive.yaml's wheel box: a model with steering authority
      explore_u_min: [0.0, -1.5]
      explore_u_max: [0.6, 1.5]
    io:
      state:
        type: nav_msgs/msg/Odometry
        topic: /odom
        fields: [pose.pose.position.x, pose.pose.position.y, yaw(pose.pose.orientation)]
      command:
        type: geometry_msgs/msg/Twist
        topic: /cmd_vel
        fields: [linear.x, angular.z]
    sim:
      tf_s: 130.6637
      runs: 10
      seed: 1
