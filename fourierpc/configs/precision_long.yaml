# Built-in precision task, the longer CPU run: precision.yaml's recipe for 3,000 optimiser steps (about 13 minutes of training on a free 2-core CPU), evaluated on the same 50 fixed episodes.
# extends: precision.yaml
# Measured in the learning-curve study with the recipe before 2026-12-24 (32 patches, 4 denoiser blocks,
# Fourier-mapped proprioception; docs: guide/learning.md, "Sixth round"; run AJ, one thread): 41/50 (82%) at
# 3,000 steps, median 1.7 mm (42/50 at 4,000, 43/50 at 5,000); Cartesian cloud and plain proprioception at the
# same budget (run AK): 19/50 (38%), 6.5 mm. Three training seeds: 41, 40 and 35 of 50, bootstrap IQM 77.5%
# against 37.3% with both maps off. With today's precision.yaml (16 patches, 3 blocks, plain proprioception)
# at 3,000 steps: 40, 40 and 39 of 50 over three seeds (docs: experiments log, "The main job in 15 minutes").
trainer:
  max_steps: 3000
  default_root_dir: runs/precision_long
