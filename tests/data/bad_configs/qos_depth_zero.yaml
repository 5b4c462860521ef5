# qos.<topic>.depth is 1..=10000
/**:
  ros__parameters:
    qos:
      command:
        depth: 0
