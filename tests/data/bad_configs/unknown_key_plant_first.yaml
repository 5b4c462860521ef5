# unknown key as the very first key of a section
/**:
  ros__parameters:
    plant:
      modle: van_der_pol
