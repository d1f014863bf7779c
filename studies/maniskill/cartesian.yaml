# Lever: Cartesian point features instead of the paper's Fourier features (nothing else changes)
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
