# Real robot: PointPatch + FF and RGB (MultiModal) on your recordings, with the paper's real-world settings
#
# Paper settings reproduced here: max depth 2 m, a workspace crop (no table removal), random downsampling
# to 32768 points then 1 cm voxels, VariableJitter sigma_max 1 mm, the PointPatch + RGB multimodal encoder
# with log-spaced Fourier features (L=16, 4 m .. 2 cm), 4 blocks / 4 heads / 256 dims, AdamW (lr 1e-4,
# betas 0.9/0.9, weight decay 0.05), EMA 0.995, EDM sigma 0.001..80, 10 DDIM steps, history 1.
# The paper lists the action chunk only for simulation (ManiSkill 10, RoboCasa 20); the real setup uses
# the RoboCasa camera layout (two static cameras + one in-hand), so H = 20 here. No proprioception
# (use_states false), as in the paper. Not in the paper: actions executed per chunk (action_steps 1,
# closed loop, as measured on the precision task: docs/guide/learning.md).
#
# Usage: fourierpc fit --config real.yaml --data.init_args.recording_dir /path/to/recording
#        (record in the format of docs/guide/data.md; `fourierpc data check PATH` validates it first)
#        fourierpc fit --config real.yaml --data.init_args.paths [bags/] --data.init_args.mapping rig.yaml
#        (ROS bags, DP3 zarr stores, LeRobot v3 folders: docs/guide/byod.md)
seed_everything: 0
trainer:
  max_epochs: 50
  log_every_n_steps: 10
  default_root_dir: runs/real
  callbacks:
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
      class_path: MultiModal
      init_args:
        encoders:
          - class_path: PointPatch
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
          - class_path: fourierpc.encoders.RGB   # full path: torchvision also has an RGB class
            init_args:
              pretrained: false   # the "(pretrained)" variant: a local ConvNeXt V2 nano weights file
              token_dim: 256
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
    lr: 1.0e-4
    betas: [0.9, 0.9]
    weight_decay: 0.05
    ema_decay: 0.995
    action_steps: 1           # not in the paper: closed loop, as measured on the precision task
    # goal_encoder: the paper's frozen CLIP RN-50 needs its weights as a local file:
    #   class_path: CLIPGoalEncoder
    #   init_args: {pretrained: /path/to/RN50.pt}
    # left out, the offline default (all-MiniLM-L6-v2) is used
data:
  class_path: fourierpc.integrations.real.RealRobotDataModule
  init_args:
    recording_dir: null                    # set to your recording (or `paths`, a list of them)
    paths: null                            # several recordings / ROS bags / DP3 zarr stores / LeRobot folders
    mapping: null                          # the mapping YAML of a ROS bag, DP3 or LeRobot source (docs: Bring your own data)
    cameras: null                          # all cameras of the recording (the paper: left, right, wrist)
    max_depth: 2.0
    crop_min: [-0.5, -0.7, -0.05]          # workspace box in the robot base frame, metres: set to yours
    crop_max: [1.0, 0.7, 0.8]
    table_height: null                     # the paper removes the table only in ManiSkill
    num_random: 32768
    voxel_size: 0.01
    skip_empty: false
    use_rgb: true
    use_states: false                      # the paper's policies see no proprioception
    image_size: 224
    horizon: 20
    history: 1
    batch_size: 64
    num_workers: 4
    val_fraction: 0.1
    train_transform:
      class_path: VariableJitter
      init_args:
        sigma_max: 0.001
