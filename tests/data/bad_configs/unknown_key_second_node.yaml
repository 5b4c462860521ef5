# the second node entry is merged too, and checked
/**:
  ros__parameters:
    plant: {model: van_der_pol}
knr_controller:
  ros__parameters:
    controller: {alpha: 10.0, gain: 2}
