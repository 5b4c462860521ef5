# controller has no key "bogus"
/**:
  ros__parameters:
    controller:
      alpha: 20.0
      bogus: 1
