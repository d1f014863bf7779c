# Built-in precision task with the PCM encoder + Fourier features (Point Cloud Matters' PointNet, 1 token).
# extends: precision.yaml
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
