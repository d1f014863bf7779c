# Built-in precision task with Fourier-mapped proprioception: precision.yaml with the peg pose through the paper's Fourier map too (the one switch that measures that lever alone).
# extends: precision.yaml
# Measured (docs: experiments log, "The factorial under one recipe"): at 3,000 steps over three training seeds on
# episodes 5000-5049, 78.9% [74.7, 82.8] over clearances 2-16 mm against 79.9% [76.0, 83.3] with plain
# proprioception (precision.yaml); on a Cartesian cloud the map costs 8 points (36.8% against 45.0%).
# With Fourier features on the cloud the proprioception's map adds nothing measurable, so the main job drops it.
trainer:
  default_root_dir: runs/precision_proprio_ff
model:
  init_args:
    proprio_fourier: true
