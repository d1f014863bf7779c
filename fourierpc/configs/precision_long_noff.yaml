# Built-in precision task, the longer CPU run's Cartesian baseline: precision_long.yaml with CartesianFeatures instead of Fourier features on the point cloud (the one switch).
# extends: precision_long.yaml
trainer:
  default_root_dir: runs/precision_long_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
