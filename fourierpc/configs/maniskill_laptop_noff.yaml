# maniskill_laptop.yaml with Cartesian point features: the paper's comparison at the two-hour laptop size
# extends: maniskill_laptop.yaml
#
# Differs from maniskill_laptop.yaml in the point features alone (tests/test_config_pairs.py checks it).
#   fourierpc fit --config maniskill_laptop_noff.yaml
trainer:
  default_root_dir: runs/maniskill_laptop_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
