# controller.safe_command is zero or hold
/**:
  ros__parameters:
    controller:
      safe_command: brake
