# One GPU, minutes: the paper's network (256x256 renders, DINO ViT-S/16, last two blocks fine-tuned when
# pretrained weights are given, K=4 refinement blocks) in bf16, with the ridge base, sized so that both
# networks of one garment train within benchmarks/gpu_check.sh's 10 minutes on one H100 (4 min each).
# Pretrained DINO weights: set model.encoder.weights to a local file; without one the whole encoder trains.
render:
  image_size: 256
model:
  encoder:
    arch: vit
    timm_name: vit_small_patch16_224
    patch_size: null          # 16 -> 16x16 tokens
    embed_dim: null           # 384
    depth: null               # 12
    num_heads: null           # 6
    weights: null
    trainable_blocks: -1      # all, from random init; 2 with DINO weights (the paper)
    input_norm: imagenet
    resnet_dim: 384
  refine:
    num_blocks: 4
    num_heads: 6
    mlp_ratio: 4.0
    body_attention: true
    cross_pos: false
  decoder:
    channels: 256
    res_blocks: 2
    min_channels: 32
    groups: 8
    skip_channels: 32         # beyond the paper: a full-resolution path from the template, body and base pixels
  separate_body_encoder: false
  base: ridge
  base_components: 128        # the ridge base reads 128 components of the body image (32 before)
  base_lambda: 1.0
  base_anchor: true           # beyond the paper: the position ridge fits the residual over the posed-body pixel
  base_kernel: 10.0           # beyond the paper: a Gaussian kernel beside the linear one (kernel ridge base)
  base_kernel_width: 0.5
  base_kernel_rank: 128
  base_history: [3, 9]        # beyond the paper: the kernel also sees the recent motion
  base_anchor_gain: 0.5        # beyond the paper: a loose garment's pixel follows its body pixel by a fitted factor
  base_anchor_gain_loose_only: true
  base_garment_bones: true      # beyond the paper: the ridge base weighs body pixels by the garment's bones
  residual_scale: auto          # the decoder's output in units of the training residual's RMS
  base_crossfit: 5              # the network trains over out-of-fold bases, the residual it meets on new motion
data:
  val_split: val
  val_max_frames: 64
  train_max_frames: null
  cache: true
  num_workers: 0
optim:
  lr: 2.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  warmup_steps: 100
  schedule: cosine
  min_lr_ratio: 0.1
  grad_clip: 1.0
iterations: 20000             # the time budget below ends it first
batch_size: 32
seed: 0
val_every: 500
ckpt_every: 500
log_every: 50
max_minutes: 4.0
device: cuda
precision: bf16
threads: null
