# Built-in precision task, the longer CPU run: precision.yaml's recipe for 3,000 optimiser steps (about 16 minutes of training on a free 2-core CPU), evaluated on the same 50 fixed episodes.
# extends: precision.yaml
# Measured in the learning-curve study (docs: guide/learning.md, "Sixth round"; run AJ, trained with one
# thread): 41/50 (82%) at 3,000 steps, median 1.7 mm (42/50 at 4,000, 43/50 at 5,000);
# Cartesian cloud and plain proprioception at the same budget (run AK, both maps off): 19/50 (38%), 6.5 mm.
# Three training seeds (that page, "The precision study"): 41, 40 and 35 of 50, bootstrap IQM 77.5% against
# 37.3% with both maps off; at 4,000 steps the three seeds reach 42, 43 and 40 of 50. Against the
# proprioception's map alone off (precision_plain_proprio.yaml, three seeds, episodes 5000-5049):
# 77.5% [73.7, 81.2] against 79.4% [75.8, 82.7] over clearances 2-16 mm.
trainer:
  max_steps: 3000
  default_root_dir: runs/precision_long
