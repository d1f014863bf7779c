# ManiSkill3: one PointPatch + FF policy on the paper's four tasks (PullCube, PushCube, PokeCube, RollBall)
#
# Paper settings reproduced here: one multi-task policy trained and evaluated on the four tasks (the goal
# text names the task), one static 128x128 camera (the task's base_camera), max depth 2 m, a workspace crop
# with the table and ground removed (the plane z <= 0.005 m), random downsampling to 32768 points then
# 1 cm voxels, VariableJitter sigma_max 5 mm (per-cloud scale, uniform per point), 500 demos per task, the
# target position as an extra goal token (the four tasks mark their target by colour), no proprioception
# (the paper's policies see none), action chunk H = 10, history 1, 150 epochs, PointPatch with log-spaced
# Fourier features (L=16, 4 m .. 2 cm), 4 blocks / 4 heads / 256 dims, AdamW (lr 1e-4, betas 0.9/0.9,
# weight decay 0.05), EMA 0.995, EDM sigma 0.001..80, 10 DDIM steps, CLIP RN-50 goal encoder.
# Not in the paper: actions executed per chunk (action_steps 1, closed loop, as measured on the precision
# task: docs/guide/learning.md).
#
# Make demos:  fourierpc demos maniskill --env all --num 500      # the four tasks, into data/maniskill
# Train:       fourierpc fit --config maniskill.yaml              # data.tasks drives the data and the rollouts
seed_everything: 0
trainer:
  max_epochs: 150
  log_every_n_steps: 10
  default_root_dir: runs/maniskill
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs: null                         # the tasks of data.init_args.tasks, observed as the demos were
        every_n_epochs: 30
        episodes_per_task: 100             # the paper's 100 rollouts per ManiSkill task
        seed: 2000                         # episodes 2000-2099: the report range, never a demo's seed (demos: 0 up)
        stop_on_success: false             # whole episodes: success_once (success) and success_at_end (at end)
        num_workers: 2                     # env worker processes
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints   # = trainer.default_root_dir/checkpoints; `--ckpt_path last` resumes from it
        save_last: true
        every_n_epochs: 30            # the paper evaluates at 60%, 80% and 100% of training
        save_top_k: -1
    - class_path: PreemptionCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints   # = trainer.default_root_dir/checkpoints; `--ckpt_path last` resumes from it
model:
  class_path: fourierpc.policy.DiffusionPolicy
  init_args:
    encoder:
      class_path: PointPatch
      init_args:
        point_features:
          class_path: FourierFeatures
          init_args:
            num_bands: 16
            max_wavelength: 4.0
            min_wavelength: 0.02
        num_patches: 64
        patch_size: 32
        token_dim: 256
    goal_encoder:
      class_path: CLIPGoalEncoder
      init_args:
        model_name: RN50
        pretrained: openai        # needs the internet once; or a local weights file path
    embed_dim: 256
    num_blocks: 4
    num_heads: 4
    attn_dropout: 0.3
    resid_dropout: 0.1
    mlp_dropout: 0.1
    edm:
      class_path: EDM           # the paper's EDM: sigma 0.001 .. 80, "exponential time steps"
      init_args: {sigma_min: 0.001, sigma_max: 80.0, noise_distribution: exponential}
    num_steps: 10
    sampler: ddim
    action_steps: 1           # not in the paper: closed loop, as measured on the precision task
    lr: 1.0e-4
    betas: [0.9, 0.9]
    weight_decay: 0.05
    ema_decay: 0.995
data:
  class_path: fourierpc.integrations.maniskill.ManiSkillDataModule
  init_args:
    tasks: [PullCube-v1, PushCube-v1, PokeCube-v1, RollBall-v1]   # the paper's four; demos under root
    root: data/maniskill
    cache_dir: data/maniskill/cache
    num_demos: 500
    proprio_keys: []          # the paper's policies see no proprioception
    preprocessor:
      class_path: fourierpc.geometry.PointCloudPreprocessor
      init_args:
        max_depth: 2.0
        crop_min: [-1.0, -1.2, -0.05]
        crop_max: [1.0, 1.2, 1.2]
        table_height: 0.0
        table_margin: 0.005
        num_random: 32768
        voxel_size: 0.01
        allow_empty: true
    target_actor: auto
    horizon: 10
    history: 1
    batch_size: 64
    num_workers: 4
    val_fraction: 0.1
    train_transform:
      class_path: VariableJitter
      init_args:
        sigma_max: 0.005
