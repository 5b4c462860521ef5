# qos.<topic>.reliability is reliable or best_effort
/**:
  ros__parameters:
    qos:
      state:
        reliability: sometimes
