# qos overrides exist only for the topics knr has
/**:
  ros__parameters:
    qos:
      clock:
        depth: 5
