# Built-in precision task (peg into a 4 mm-clearance slot): PointPatch + Fourier features, EDM policy, rollouts. README's main job.
# The recipe is the one the learning-curve study measured (docs: guide/learning.md): the cloud in the end
# effector's frame (EndEffectorFrame, turned with the yaw), plain proprioception, DART-style demonstrations (the
# data's default), no dropout, log-normal noise levels, lr 1e-3 with warm-up, 500 demos, batch 64, cameras
# dithered by half a pixel per frame, a fixed step budget; 16 patches and 3 denoiser blocks (a 2.0x faster
# optimiser step than 32 and 4, no worse on the learning curve: docs' experiments log, "The main job in 15 minutes").
seed_everything: 0
trainer:
  max_epochs: -1
  max_steps: 2500          # at batch 64: 40-42/50 over three seeds; make demo 14-15 min after install on a free 2-core CPU
  default_root_dir: runs/precision
  accelerator: auto
  devices: 1
  log_every_n_steps: 10
  check_val_every_n_epoch: 10
  gradient_clip_val: 1.0
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs: [precision]
        every_n_epochs: 0          # once, at fit end, on 50 fixed episodes (seeds 0-49)
        episodes_per_task: 50
        seed: 0
        at_fit_end: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints   # = trainer.default_root_dir/checkpoints; `--ckpt_path last` resumes from it
        save_last: true
        every_n_train_steps: 500
        save_top_k: -1
    - class_path: PreemptionCheckpoint        # SIGTERM (cluster pre-emption) saves preempted.ckpt, resumed exactly
      init_args:
        dirpath: ${....default_root_dir}/checkpoints   # = trainer.default_root_dir/checkpoints; `--ckpt_path last` resumes from it
model:
  class_path: DiffusionPolicy
  init_args:
    encoder:
      class_path: PointPatch
      init_args:
        point_features:
          class_path: FourierFeatures   # the paper's map: L=16, 4 m .. 2 cm (precision_noff.yaml: CartesianFeatures)
          init_args: {num_bands: 16, max_wavelength: 4.0, min_wavelength: 0.02}
        num_patches: 16        # 32 (half the cloud covered) learned no better per step at about 1.6x the step time
        patch_size: 16
        token_dim: 128
        depth: 1
        num_heads: 4
        pointnet_width: 32
    goal_encoder:
      class_path: SentenceGoalEncoder
    embed_dim: 128        # the paper's 256 is precision_paper.yaml; 128 keeps the main job near 15 min on 2 CPU cores
    num_blocks: 3         # the paper's 4 is precision_paper.yaml; 3 learned no worse per step here
    num_heads: 4
    attn_dropout: 0.0         # the paper's 0.3 / 0.1 / 0.1 keep yaw from being learned in a CPU budget
    resid_dropout: 0.0
    mlp_dropout: 0.0
    edm:
      class_path: EDM
      init_args: {noise_distribution: lognormal}   # EDM's P_mean -1.2, P_std 1.2
    proprio_fourier: false    # plain peg pose: its Fourier map adds nothing once the cloud has it (precision_proprio_ff.yaml, 3 seeds)
    reference_frame:
      class_path: EndEffectorFrame   # the cloud relative to the peg tip (obs.ee_pose), turned with its yaw ...
      init_args: {rotation: yaw, action_dims: [0, 1]}   # ... and dx, dy predicted in that frame
    num_steps: 10
    sampler: ddim
    action_steps: 1           # re-plan after every action (closed loop): 15/20 against 5/20 with the whole chunk of 10
    lr: 1.0e-3
    warmup_steps: 200
    weight_decay: 0.05
    ema_decay: 0.995
data:
  class_path: PrecisionDataModule
  init_args:
    num_demos: 500
    miss_prob: 0.5           # half the demos set the peg down off the slot first, then recover (docs: learning.md)
    clearance: 0.004
    horizon: 10
    history: 1
    batch_size: 64           # learns in 2,000 steps what batch 32 learns in about 6,000 (run AD in learning.md)
    env_overrides:
      pixel_jitter: 0.5      # sub-pixel dithering of the cameras' grid every frame: 41/50 against 32/50 at 3,000 steps (runs AJ, AD)
    num_workers: 2
    train_transform:
      class_path: VariableJitter
      init_args: {sigma_max: 0.001, distribution: gaussian}   # as the learning curves were measured (the paper's is uniform)
