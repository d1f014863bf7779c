# ManiSkill3 on a laptop: PushCube-v1 from a few motion-planned demos, CPU-sized model, 10 rollouts at the end
# extends: maniskill.yaml
#
# The documented small-scale chain (docs/guide/simulation.md), about 15 minutes on a 2-core CPU:
#   fourierpc demos maniskill --env PushCube-v1 --num 30 --out data/maniskill
#   fourierpc fit --config maniskill_quick.yaml
#   fourierpc rollout --ckpt runs/maniskill_quick/checkpoints/last.ckpt --env maniskill \
#     --env-kwargs '{"env_id": "PushCube-v1"}' --episodes 20
# Sizes follow precision.yaml; the goal encoder is the packaged offline sentence encoder instead of CLIP.
trainer:
  max_epochs: 30
  default_root_dir: runs/maniskill_quick
  check_val_every_n_epoch: 10
  gradient_clip_val: 1.0
  callbacks:
    - class_path: RolloutCallback
      init_args:
        envs:
          - {name: maniskill, env_id: PushCube-v1}
        every_n_epochs: 0             # only at fit end
        episodes_per_task: 10
        seed: 0
        at_fit_end: true
    - class_path: lightning.pytorch.callbacks.ModelCheckpoint
      init_args:
        dirpath: ${....default_root_dir}/checkpoints
        save_last: true
        every_n_epochs: 10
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
data:
  class_path: fourierpc.data.maniskill.ManiSkillDataModule
  init_args:
    paths:
      - data/maniskill/PushCube-v1/motionplanning/trajectory.pointcloud.pd_ee_delta_pos.physx_cpu.h5
    cache_dir: data/maniskill/PushCube-v1/cache
    num_demos: 30
    batch_size: 32
    num_workers: 2
