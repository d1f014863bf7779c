# Built-in precision task with the DP3 encoder on Cartesian coordinates (the baseline of precision_dp3.yaml: the point features alone differ).
# extends: precision_dp3.yaml
trainer:
  default_root_dir: runs/precision_dp3_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
