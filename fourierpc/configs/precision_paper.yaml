# Built-in precision task at the paper's model size (PointPatch 64x32, 4-block 256-wide encoder and denoiser); for a GPU.
# extends: precision.yaml
trainer:
  default_root_dir: runs/precision_paper
  max_epochs: 150
  max_steps: -1          # precision.yaml's 2,500-step budget would end the run long before 150 epochs
model:
  init_args:
    encoder:
      init_args:
        num_patches: 64
        patch_size: 32
        token_dim: 256
        depth: 4
        pointnet_width: 128
    embed_dim: 256
    num_blocks: 4
data:
  init_args:
    batch_size: 64
    num_demos: 500
