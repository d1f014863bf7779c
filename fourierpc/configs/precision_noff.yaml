# Built-in precision task, Cartesian baseline: precision.yaml with CartesianFeatures instead of Fourier features on the point cloud (the one switch; proprioception as in precision.yaml).
# extends: precision.yaml
trainer:
  default_root_dir: runs/precision_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
