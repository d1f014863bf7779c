# Built-in precision task with the PCM encoder + Fourier features (Point Cloud Matters' PointNet, 1 token).
# extends: precision.yaml
# 3 training seeds x 3,000 steps (--trainer.max_steps=3000), episodes 5000-5049 at 2/4/8/16 mm: 28.5 % [24.2, 32.7] against precision_pcm_noff.yaml's
# 36.2 % [32.0, 40.2]: PCM does not learn the task at this budget, and FF does not help it (docs' experiments log, "PCM with the recipe").
trainer:
  default_root_dir: runs/precision_pcm
model:
  init_args:
    encoder:
      class_path: PCM
      init_args:
        point_features:
          class_path: FourierFeatures
        num_patches: 32
        patch_size: 16
        token_dim: 128
