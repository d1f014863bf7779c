# Built-in precision task, the longer CPU run's Cartesian baseline: precision_long.yaml with CartesianFeatures instead of Fourier features (cloud and proprioception).
# extends: precision_long.yaml
trainer:
  default_root_dir: runs/precision_long_noff
model:
  init_args:
    proprio_fourier: false
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
