# Built-in precision task with the PCM encoder on Cartesian coordinates (the baseline of precision_pcm.yaml: the point features alone differ).
# extends: precision_pcm.yaml
trainer:
  default_root_dir: runs/precision_pcm_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
