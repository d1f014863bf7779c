# Built-in precision task, privileged-state oracle: no point cloud; the goal slot's true pose is the target token and the peg pose the proprio token. The ceiling every encoder is measured against.
# extends: precision.yaml
model:
  init_args:
    reference_frame:
      init_args:
        target_dims: 2        # the slot's x, y relative to the peg ...
        target_yaw_dim: 2     # ... and its yaw relative to the peg's
    encoder:
      class_path: NoObservation
      init_args: {token_dim: 128, num_tokens: 1}
data:
  init_args:
    observe_target: true
    batch_size: 32           # as measured (run AF in learning.md: 50/50 from 1,000 steps)
    env_overrides: null      # the oracle reads no cloud: no camera dithering
trainer:
  default_root_dir: runs/precision_oracle
  max_steps: 5000
