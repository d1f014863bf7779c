# ManiSkill3 on a laptop: the paper's four tasks from a few demos each, CPU-sized model, rollouts at the end
# extends: maniskill.yaml
#
# The documented small-scale chain (docs/guide/simulation.md), on a 2-core CPU:
#   fourierpc demos maniskill --env all --num 50 --out data/maniskill
#   fourierpc fit --config maniskill_quick.yaml
# maniskill_quick_noff.yaml is the same with Cartesian point features (the paper's comparison).
# Sizes and the CPU-budget recipe (no dropout, log-normal noise levels, lr 1e-3 with warm-up) follow
# precision.yaml; the goal encoder is the packaged offline sentence encoder instead of CLIP. Inputs as the
# paper's (no proprioception, the target token, the world frame), as maniskill.yaml.
# Measured (docs/experiments/maniskill.md): demos 12 min on 2 cores; fit 43-53 min with one thread beside the
# _noff run (4,000 steps 19.5-27 min, 200 rollouts 23.5-27 min); 31.5% over the four tasks (bootstrap IQM
# over three training seeds; Cartesian 27.0%).
# With --data.init_args.num_demos=150 (one seed): 34.0% against 28.5%, still rising at 4,000 steps; FF goes
# on to 42.5% at 8,000 steps while Cartesian stays at 29.0%: maniskill_laptop.yaml ships that budget.
trainer:
  max_epochs: -1
  max_steps: 4000
  default_root_dir: runs/maniskill_quick
  check_val_every_n_epoch: 10
  gradient_clip_val: 1.0
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs: null                    # the four tasks of data.init_args.tasks
        every_n_epochs: 0             # only at fit end
        episodes_per_task: 50
        seed: 2000                    # episodes 2000-2049: the report range (demos use seeds 0 up, levers were chosen on 1000 up)
        stop_on_success: false        # whole episodes: success once (success) and at the end (at end)
        num_workers: 2                # env worker processes
        at_fit_end: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
        save_last: true
        every_n_train_steps: 500
        every_n_epochs: null          # (maniskill.yaml checkpoints by epoch)
        save_top_k: -1
    - class_path: PreemptionCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
model:
  class_path: fourierpc.policy.DiffusionPolicy
  init_args:
    encoder:
      class_path: PointPatch
      init_args:
        point_features:
          class_path: FourierFeatures
          init_args: {num_bands: 16, max_wavelength: 4.0, min_wavelength: 0.02}
        num_patches: 32
        patch_size: 16
        token_dim: 128
        depth: 1
        num_heads: 4
        pointnet_width: 32
    goal_encoder:
      class_path: SentenceGoalEncoder
    embed_dim: 128
    # the CPU-budget recipe of precision.yaml (docs: guide/learning.md), where its reasoning holds here too:
    attn_dropout: 0.0         # dropout slows learning within a CPU budget
    resid_dropout: 0.0
    mlp_dropout: 0.0
    edm:
      class_path: EDM
      init_args: {noise_distribution: lognormal}   # EDM's P_mean -1.2, P_std 1.2
    lr: 1.0e-3
    warmup_steps: 200
data:
  class_path: fourierpc.integrations.maniskill.ManiSkillDataModule
  init_args:
    tasks: [PullCube-v1, PushCube-v1, PokeCube-v1, RollBall-v1]
    root: data/maniskill
    cache_dir: data/maniskill/cache_quick
    num_demos: 50
    batch_size: 32
    num_workers: 2
