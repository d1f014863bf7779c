# Built-in precision task, Cartesian baseline: precision.yaml with CartesianFeatures instead of Fourier features on the point cloud (the one switch; proprioception as in precision.yaml).
# extends: precision.yaml
# Measured (docs: experiments log, "The factorial under one recipe"): at 3,000 steps over three training seeds on
# episodes 5000-5049, 45.0% [40.8, 49.2] over clearances 2-16 mm against precision.yaml's 79.9% [76.0, 83.3].
trainer:
  default_root_dir: runs/precision_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
