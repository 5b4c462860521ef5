/**:
  ros__parameters:
    plant:
      substeps: 0
