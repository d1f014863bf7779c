# Built-in precision task with plain proprioception: precision.yaml without the Fourier map of the proprioception token (the one switch that measures that lever alone).
# extends: precision.yaml
# Measured (docs: experiments log, "The factorial, first half"): at 3,000 steps over three training seeds on
# episodes 5000-5049, 79.4% [75.8, 82.7] over clearances 2-16 mm against 77.5% [73.7, 81.2] with the map on
# (precision_long.yaml): with Fourier features on the cloud the proprioception's map adds nothing measurable.
trainer:
  default_root_dir: runs/precision_plain_proprio
model:
  init_args:
    proprio_fourier: false
