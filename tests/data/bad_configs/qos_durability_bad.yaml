# qos.<topic>.durability is volatile or transient_local
/**:
  ros__parameters:
    qos:
      model:
        durability: persistent
