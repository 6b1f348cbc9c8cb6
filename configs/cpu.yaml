# Small CPU configuration (the default of `skinfree train`): trains f_p and f_n on the demo dataset
# in minutes on a 2-core machine. Same design as the paper's network (configs/paper.yaml), scaled down:
# 64x64 renders, a 4-block ViT of DINO's ViT-Ti width with 8x8 patches (8x8 = 64 tokens of width 192),
# K=2 refinement blocks. No pretrained weights exist at this size, so the whole encoder is trained.
# One change beyond the paper: the decoder's residual is added to a closed-form ridge map of the posed-body
# image (model.base: ridge) instead of the template image; for positions the ridge fits the residual over a
# pixel-aligned anchor, the posed body's pixel plus its mean offset (model.base_anchor), and the map from the
# body image is a kernel ridge, linear plus Gaussian (model.base_kernel), whose Gaussian part also sees the
# body's recent motion (model.base_history); on loose garments each pixel follows its body pixel by a fitted
# factor (model.base_anchor_gain).
render:
  image_size: 64              # the networks' images, front and back (render.fov_deg, render.margin: the framing)
model:
  encoder:
    arch: vit
    timm_name: vit_tiny_patch16_224
    patch_size: 8
    embed_dim: null           # 192
    depth: 4
    num_heads: null           # 3
    weights: null
    trainable_blocks: -1      # all (random init); the paper trains the last 2 of a pretrained DINO
    input_norm: imagenet
    resnet_dim: 384
  refine:
    num_blocks: 2
    num_heads: 3
    mlp_ratio: 4.0
    body_attention: true
  decoder:
    channels: 128
    res_blocks: 2
    min_channels: 32
    groups: 8
    skip_channels: 32         # beyond the paper: a full-resolution path from the template, body and base pixels
  separate_body_encoder: false
  base: ridge                 # beyond the paper: residual over a ridge map of the body image (paper: template)
  base_components: 128        # the ridge base reads 128 components of the body image (32 before)
  base_lambda: 1.0
  base_anchor: true           # beyond the paper: the position ridge fits the residual over the posed-body pixel
  base_kernel: 10.0           # beyond the paper: a Gaussian kernel beside the linear one (kernel ridge base)
  base_kernel_width: 0.5
  base_kernel_rank: 128
  base_history: [3, 9]        # beyond the paper: the kernel also sees the body's change since 3 and 9 frames before
  base_anchor_gain: 0.5        # beyond the paper: a loose garment's pixel follows its body pixel by a fitted factor
  base_anchor_gain_loose_only: true
  base_garment_bones: true      # beyond the paper: the ridge base weighs body pixels by the garment's bones
  residual_scale: auto          # the decoder's output in units of the training residual's RMS
  base_crossfit: 5              # the network trains over out-of-fold bases, the residual it meets on new motion
data:
  val_split: val
  val_max_frames: 96
  train_max_frames: null
  cache: true
  num_workers: 0
optim:
  lr: 3.0e-4
  betas: [0.9, 0.999]
  weight_decay: 0.0
  warmup_steps: 20
  schedule: cosine
  min_lr_ratio: 0.1
  grad_clip: 1.0
iterations: 250               # per network
batch_size: 8
seed: 0
val_every: 50
ckpt_every: 50
log_every: 10
max_minutes: null
device: auto
precision: fp32
threads: 1                    # one thread: 3x faster than two on the shared 2-core machine
