# controller.trigger is timer or state
/**:
  ros__parameters:
    controller:
      trigger: event
