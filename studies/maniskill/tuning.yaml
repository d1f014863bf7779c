# ManiSkill3 lever screening (docs/experiments/log.md, "ManiSkill3 on a laptop"): add after maniskill_quick.yaml
#   OMP_NUM_THREADS=1 fourierpc fit --config maniskill_quick.yaml --config studies/maniskill/tuning.yaml \
#       [--config studies/maniskill/<lever>.yaml] --trainer.default_root_dir=runs/screen/<name>
# Levers are chosen on the tuning range of episode seeds (1000-1019 here); tables are reported on the
# report range (2000 up, the shipped configs' seed), which no choice ever looked at. Demonstrations use
# seeds from 0 up (at most about 1.4 x their number), so neither range replays one.
trainer:
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs: null
        every_n_epochs: 0
        episodes_per_task: 20
        seed: 1000              # the tuning range
        stop_on_success: false  # ManiSkill's protocol: success_once and success_at_end
        at_fit_end: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
        save_last: true
        every_n_train_steps: 500
        every_n_epochs: null
        save_top_k: -1
data:
  init_args:
    num_demos: 50
    cache_dir: data/maniskill/cache_50
    num_workers: 0              # one process per run: two runs side by side, one thread each
