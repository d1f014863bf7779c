# maniskill_quick.yaml with Cartesian point features: the paper's comparison on its ManiSkill3 tasks, at laptop size
# extends: maniskill_quick.yaml
#
# Differs from maniskill_quick.yaml in the point features alone (tests/test_config_pairs.py checks it).
#   fourierpc fit --config maniskill_quick_noff.yaml
trainer:
  default_root_dir: runs/maniskill_quick_noff
model:
  init_args:
    encoder:
      init_args:
        point_features:
          class_path: CartesianFeatures
