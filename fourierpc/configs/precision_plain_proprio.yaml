# Built-in precision task with plain proprioception: precision.yaml without the Fourier map of the proprioception token (the one switch that measures that lever alone).
# extends: precision.yaml
trainer:
  default_root_dir: runs/precision_plain_proprio
model:
  init_args:
    proprio_fourier: false
