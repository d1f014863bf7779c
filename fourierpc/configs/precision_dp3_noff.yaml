# Built-in precision task with the DP3 encoder on Cartesian coordinates (the baseline of precision_dp3.yaml).
# extends: precision_dp3.yaml
model:
  init_args:
    proprio_fourier: false   # no Fourier features anywhere in the baseline
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
