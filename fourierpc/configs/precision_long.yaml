# Built-in precision task, the longer CPU run: precision.yaml's recipe for 8,000 optimiser steps (about 35 minutes on a free 2-core CPU), evaluated on the same 50 fixed episodes.
# extends: precision.yaml
# Measured in the learning-curve study (docs: guide/learning.md); precision_long_noff.yaml is its
# Cartesian counterpart at the same budget.
trainer:
  max_steps: 8000
  default_root_dir: runs/precision_long
