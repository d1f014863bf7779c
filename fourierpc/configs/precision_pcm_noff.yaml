# Built-in precision task with the PCM encoder on Cartesian coordinates (the baseline of precision_pcm.yaml: the point features alone differ).
# extends: precision_pcm.yaml
# 3 training seeds x 3,000 steps (--trainer.max_steps=3000), episodes 5000-5049 at 2/4/8/16 mm: 36.2 % [32.0, 40.2] against precision_pcm.yaml's 28.5 % [24.2, 32.7].
trainer:
  default_root_dir: runs/precision_pcm_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
