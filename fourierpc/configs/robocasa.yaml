# RoboCasa: one PointPatch + FF policy on the paper's 16 RoboCasa atomic tasks, replayed to depth (2 agent-view + eye-in-hand)
#
# Paper settings reproduced here: one multi-task policy trained and evaluated on the 16 tasks of the
# paper's appendix table (goal texts from that table; TurnSinkSpout, TurnOnStove and TurnOffStove keep each
# episode's own text, since their goal varies per episode), RoboCasa's two agent-view cameras and the
# eye-in-hand camera at 224x224 (depth made by replaying the demos' states), max depth 10 m, no crop or
# table removal (the episode cache keeps every coordinate to 0.1 mm), random downsampling to 32768 points
# then 1 cm voxels, VariableJitter sigma_max 2 mm (per-cloud scale, uniform per point), 50 demos per task,
# no proprioception (the paper's policies see none), 7-D actions (eef position, rotation, gripper), action
# chunk H = 20, history 1, 50 epochs, PointPatch with log-spaced Fourier features (L=16, 4 m .. 2 cm),
# 4 blocks / 4 heads / 256 dims, AdamW (lr 1e-4, betas 0.9/0.9, weight decay 0.05), EMA 0.995, EDM sigma
# 0.001..80, 10 DDIM steps, CLIP RN-50 goal encoder, 50 rollouts per task.
# Not in the paper: actions executed per chunk (action_steps 1, closed loop, as measured on the precision
# task: docs/guide/learning.md).
# Frame: the clouds are in RoboCasa's world frame, as the paper has them; log-spaced features with a 4 m
# longest wavelength are unique within +-2 m of the origin, so kitchen points farther out alias onto nearer
# ones (docs/reproducing.md, "Coordinate frames").
#
# Data:   <root>/<task>/demo.hdf5 for each task (link RoboCasa's downloaded demo files there)
# Train:  fourierpc fit --config robocasa.yaml          # data.tasks drives the data and the rollouts
# 8-task ablation subset: robocasa_8.yaml. Without RoboCasa, robosuite demos in the same layout work:
#   fourierpc demos robosuite --env Lift --num 50 --out data/robocasa
#   fourierpc fit --config robocasa.yaml --data.init_args.tasks '[Lift]'
seed_everything: 0
trainer:
  max_epochs: 50
  log_every_n_steps: 10
  default_root_dir: runs/robocasa
  callbacks:
    - class_path: RolloutCallback           # needs robocasa installed (not on PyPI); without it episodes fail with the reason
      init_args:
        envs: null                         # the tasks of data.init_args.tasks, observed as the demos were
        every_n_epochs: 10
        episodes_per_task: 50              # the paper's 50 rollouts per RoboCasa task
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints   # = trainer.default_root_dir/checkpoints; `--ckpt_path last` resumes from it
        save_last: true
        every_n_epochs: 10            # the paper evaluates at 60%, 80% and 100% of training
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
  class_path: fourierpc.integrations.robosuite.RoboCasaDataModule
  init_args:
    tasks: [CoffeeServeMug, CoffeeSetupMug, CoffeePressButton, TurnOnMicrowave, TurnOffMicrowave,
            TurnOnSinkFaucet, TurnOffSinkFaucet, TurnSinkSpout, TurnOnStove, TurnOffStove, OpenDrawer,
            CloseDrawer, OpenSingleDoor, CloseSingleDoor, OpenDoubleDoor, CloseDoubleDoor]   # the paper's 16
    root: data/robocasa
    cache_dir: data/robocasa/cache_16
    cameras: [robot0_agentview_left, robot0_agentview_right, robot0_eye_in_hand]
    camera_size: 224          # the paper's RoboCasa image size
    num_demos: 50
    proprio_keys: []          # the paper's policies see no proprioception
    goal_source: paper
    action_dims: 7
    preprocessor:
      class_path: fourierpc.geometry.PointCloudPreprocessor
      init_args:
        max_depth: 10.0           # no crop, as in the paper
        table_height: null
        num_random: 32768
        voxel_size: 0.01
        allow_empty: true
    horizon: 20
    history: 1
    batch_size: 64
    num_workers: 4
    val_fraction: 0.1
    train_transform:
      class_path: VariableJitter
      init_args:
        sigma_max: 0.002
