# Built-in precision task, the longer CPU run: precision.yaml's recipe for 8,000 optimiser steps (about 30 minutes on a free 2-core CPU), evaluated on the same 50 fixed episodes.
# extends: precision.yaml
# Measured in the learning-curve study (docs: guide/learning.md; run T at step 8,000, trained side by side
# with one thread): 36/50 (72%), median 1.8 mm; precision_long_noff.yaml, its Cartesian counterpart at the
# same budget (run U): 21/50 (42%), 3.0 mm. Training seed 1: 33/50 against 12/50 (the study on that page).
trainer:
  max_steps: 8000
  default_root_dir: runs/precision_long
