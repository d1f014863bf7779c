# Built-in precision task with the DP3 encoder + Fourier features (per-point MLP, max-pool, 1 token).
# extends: precision.yaml
trainer:
  default_root_dir: runs/precision_dp3
model:
  init_args:
    encoder:
      class_path: DP3
      init_args:
        point_features:
          class_path: FourierFeatures
        hidden_dims: [64, 128, 256]
        token_dim: 128
