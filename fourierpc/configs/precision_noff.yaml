# Built-in precision task, Cartesian baseline: precision.yaml with CartesianFeatures instead of Fourier features (cloud and proprioception).
# extends: precision.yaml
model:
  init_args:
    proprio_fourier: false
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
