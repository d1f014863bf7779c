# Built-in precision task with the PCM encoder on Cartesian coordinates (the baseline of precision_pcm.yaml).
# extends: precision_pcm.yaml
model:
  init_args:
    proprio_fourier: false   # no Fourier features anywhere in the baseline
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
