# The paper's image transfer networks (§3.2, §4.1): 256x256 renders, DINO ViT-S/16 encoder with its
# last two blocks fine-tuned, K=4 pose-conditioned refinement blocks, Adam at 1e-4 for 100k iterations.
# Meant for GPUs (about 31 GFLOP per view forward; on a 2-core CPU a training step takes seconds).
# Pretrained DINO weights: set model.encoder.weights to a local dino_deitsmall16_pretrain.pth
# (DINO's layout) or a timm vit_small_patch16_224.dino file; without one it starts from random init.
render:
  image_size: 256
model:
  encoder:
    arch: vit                 # resnet50 for the paper's encoder ablation
    timm_name: vit_small_patch16_224
    patch_size: null          # timm's: 16 -> 16x16 tokens at 256x256
    embed_dim: null           # 384
    depth: null               # 12
    num_heads: null           # 6
    weights: null
    trainable_blocks: 2
    input_norm: imagenet
    resnet_dim: 384
  refine:
    num_blocks: 4
    num_heads: 6
    mlp_ratio: 4.0
    body_attention: true      # false: the "w/o Body Attn." ablation (features added)
  decoder:
    channels: 256
    res_blocks: 2
    min_channels: 32
    groups: 8
    skip_channels: 0          # the paper's decoder sees the tokens only
  separate_body_encoder: false
  base: template              # the paper: output = template + decoder residual
  base_components: 32
  base_lambda: 1.0
  base_anchor: false
  base_kernel: 0.0
  base_kernel_width: 0.5
  base_kernel_rank: 0
  base_history: []
  base_anchor_gain: 0.0
  base_anchor_gain_loose_only: false
  base_garment_bones: false
  residual_scale: 1.0
  base_crossfit: 0
data:
  val_split: val
  val_max_frames: 256
  train_max_frames: null
  cache: false
  num_workers: 4
optim:
  lr: 1.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  warmup_steps: 0
  schedule: constant
  min_lr_ratio: 0.1
  grad_clip: 0.0
iterations: 100000
batch_size: 8
seed: 0
val_every: 2000
ckpt_every: 2000
log_every: 50
max_minutes: null
device: auto
precision: fp32
threads: null
