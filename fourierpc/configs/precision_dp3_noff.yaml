# Built-in precision task with the DP3 encoder on Cartesian coordinates (the baseline of precision_dp3.yaml: the point features alone differ).
# extends: precision_dp3.yaml
# 3 seeds x 3,000 steps, episodes 5000-5049 at 2/4/8/16 mm: 35.6 % [31.2, 40.3] against precision_dp3.yaml's 19.0 % [13.8, 24.3].
trainer:
  default_root_dir: runs/precision_dp3_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
