# ManiSkill3 on a laptop, the two-hour chain: maniskill_quick.yaml with 150 demos per task and 8,000 steps
# extends: maniskill_quick.yaml
#
#   fourierpc demos maniskill --env all --num 150 --out data/maniskill
#   fourierpc fit --config maniskill_laptop.yaml
# maniskill_laptop_noff.yaml is the same with Cartesian point features (the paper's comparison).
# The demos and steps were chosen on the learning curve of maniskill_quick.yaml on episodes 2000-2049
# (docs/experiments/maniskill.md, "The learning curve at 150 demonstrations per task"), so this config
# reports on episodes 3000-3049, which chose nothing.
# Measured from a fresh clone (2026-12-22, 2-core CPU, beside the _noff fit): 1 h 42 min from nothing,
# 35.5% [30.0, 41.0] against 30.5% [25.5, 35.5] with Cartesian point features (training seed 0). Over
# training seeds 0-2: 37.5% [34.0, 41.0] against 28.5% [25.3, 31.7] (bootstrap IQM, episodes 3000-3049).
trainer:
  max_steps: 8000
  default_root_dir: runs/maniskill_laptop
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs: null                    # the four tasks of data.init_args.tasks
        every_n_epochs: 0             # only at fit end
        episodes_per_task: 50
        seed: 3000                    # episodes 3000-3049: this config's report range
        stop_on_success: false        # whole episodes: success once (success) and at the end (at end)
        num_workers: 2                # env worker processes
        at_fit_end: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
        save_last: true
        every_n_train_steps: 2000
        every_n_epochs: null
        save_top_k: -1
    - class_path: PreemptionCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
data:
  init_args:
    num_demos: 150
    cache_dir: data/maniskill/cache_laptop
