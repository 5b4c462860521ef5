# "planet" is not a section
/**:
  ros__parameters:
    planet:
      model: van_der_pol
