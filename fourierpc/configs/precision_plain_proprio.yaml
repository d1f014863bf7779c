# Built-in precision task with plain proprioception: precision.yaml without the Fourier map of the proprioception token (the one switch that measures that lever alone).
# extends: precision.yaml
model:
  init_args:
    proprio_fourier: false
