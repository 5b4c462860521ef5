# sections written directly under the node name
/**:
  plant:
    model: van_der_pol
