# Built-in precision task, the longer CPU run: the best recipe of the learning-curve study (no dropout, log-normal noise levels, lr 1e-3 with warm-up, 500 demos), 16,000 steps (about an hour on a free 2-core CPU).
# extends: precision.yaml
# Measured so far (docs: "Why policies do not learn yet"): the yaw alignment starts to be learned after
# about 4,500 steps with these settings (not within 4,000 with the paper's dropouts); run here to step
# 9,000 only (7.4 mm median final distance, 4.9 degrees, 0-2 of 20 successes), not to the end.
trainer:
  max_epochs: -1
  max_steps: 16000
  default_root_dir: runs/precision_long
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs: [precision]
        every_n_epochs: 0          # evaluated once, at fit end, on the 50 fixed episodes (seeds 0-49)
        episodes_per_task: 50
        seed: 0
        at_fit_end: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
        save_last: true
        every_n_train_steps: 2000
        save_top_k: -1
    - class_path: PreemptionCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
model:
  init_args:
    attn_dropout: 0.0
    resid_dropout: 0.0
    mlp_dropout: 0.0
    noise_distribution: lognormal
    lr: 1.0e-3
    warmup_steps: 200
data:
  init_args:
    num_demos: 500
