# Built-in precision task with Fourier-mapped proprioception: precision.yaml with the peg pose through the paper's Fourier map too (the one switch that measures that lever alone).
# extends: precision.yaml
# Measured (docs: experiments log, "The factorial, first half"; the map was precision.yaml's default until
# 2026-12-24, with 32 patches and 4 denoiser blocks): at 3,000 steps over three training seeds on episodes 5000-5049, 77.5% [73.7, 81.2] over
# clearances 2-16 mm against 79.4% [75.8, 82.7] with plain proprioception (precision.yaml's setting now):
# with Fourier features on the cloud the proprioception's map adds nothing measurable, so the main job drops it.
trainer:
  default_root_dir: runs/precision_proprio_ff
model:
  init_args:
    proprio_fourier: true
