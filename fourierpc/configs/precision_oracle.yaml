# Built-in precision task, privileged-state oracle: no point cloud; the goal slot's true pose is the target token and the peg pose the proprio token. The ceiling every encoder is measured against.
# extends: precision.yaml
model:
  init_args:
    encoder:
      class_path: NoObservation
      init_args: {token_dim: 128, num_tokens: 1}
data:
  init_args:
    observe_target: true
