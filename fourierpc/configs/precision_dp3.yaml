# Built-in precision task with the DP3 encoder + Fourier features (per-point MLP, max-pool, 1 token).
# extends: precision.yaml
# 3 training seeds x 3,000 steps (--trainer.max_steps=3000), episodes 5000-5049 at 2/4/8/16 mm: 19.0 % [13.8, 24.3] against
# precision_dp3_noff.yaml's 35.6 % [31.2, 40.3]: DP3 does not learn the task at this budget, and FF hurts it (docs' experiments log, "DP3 with the recipe").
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
