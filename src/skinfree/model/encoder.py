"""Image feature encoders: DINO's ViT (through timm) and a ResNet-50 for the paper's ablation.

Both map (N, 3, H, W) images in [0, 1] to (N, M, D) patch tokens on an (H/s) x (W/s) grid, row-major,
with s the encoder stride (the ViT's patch size; 16 for the ResNet).
"""

from __future__ import annotations

import logging

import torch
from torch import nn

from skinfree.errors import SkinfreeError
from skinfree.model.config import EncoderConfig
from skinfree.model.weights import load_resnet_weights, load_vit_weights

log = logging.getLogger(__name__)

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


class _InputNorm(nn.Module):
    def __init__(self, kind: str) -> None:
        super().__init__()
        self.kind = kind
        self.register_buffer("mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if self.kind == "imagenet":
            return (x - self.mean) / self.std
        return x


class Encoder(nn.Module):
    """Common interface: ``forward(x) -> tokens``, ``grid``, ``dim``, ``stride``, freezing."""

    dim: int
    stride: int
    grid: int

    def blocks_list(self) -> list[nn.Module]:  # pragma: no cover - abstract
        raise NotImplementedError

    def always_trained(self) -> list[nn.Module]:  # pragma: no cover - abstract
        raise NotImplementedError

    def set_trainable(self, trainable_blocks: int) -> None:
        """Freeze everything but the last ``trainable_blocks`` blocks and the final layers (-1: all)."""
        if trainable_blocks < 0:
            for p in self.parameters():
                p.requires_grad_(True)
            return
        blocks = self.blocks_list()
        if trainable_blocks > len(blocks):
            raise SkinfreeError(
                f"model.encoder.trainable_blocks={trainable_blocks} but the encoder has {len(blocks)} blocks")
        for p in self.parameters():
            p.requires_grad_(False)
        for m in blocks[len(blocks) - trainable_blocks:] + self.always_trained():
            for p in m.parameters():
                p.requires_grad_(True)

    def load_weights(self, path: str) -> None:
        """Load pretrained weights from a local file (see :mod:`skinfree.model.weights`)."""
        raise NotImplementedError


class ViTEncoder(Encoder):
    """DINO's vision transformer, built by timm (``VisionTransformer``: cls token, learnt absolute
    position embeddings, pre-norm blocks, final LayerNorm, qkv bias), without a head."""

    def __init__(self, cfg: EncoderConfig, image_size: int) -> None:
        super().__init__()
        import timm
        from timm.models.vision_transformer import VisionTransformer

        kwargs = {k: v for k, v in (("patch_size", cfg.patch_size), ("embed_dim", cfg.embed_dim),
                                    ("depth", cfg.depth), ("num_heads", cfg.num_heads)) if v is not None}
        try:
            vit = timm.create_model(cfg.timm_name, pretrained=False, img_size=image_size, num_classes=0,
                                    global_pool="", **kwargs)
        except (RuntimeError, TypeError, ValueError, AssertionError) as e:
            raise SkinfreeError(f"cannot build ViT {cfg.timm_name!r} ({e})") from None
        if not isinstance(vit, VisionTransformer):
            raise SkinfreeError(f"model.encoder.timm_name={cfg.timm_name!r} is not a ViT architecture")
        if vit.num_prefix_tokens != 1 or not vit.has_class_token:
            raise SkinfreeError(f"{cfg.timm_name!r} is not DINO's ViT layout (one class token)")
        self.vit = vit
        self.norm_in = _InputNorm(cfg.input_norm)
        self.dim = vit.embed_dim
        self.stride = vit.patch_embed.patch_size[0]
        self.grid = image_size // self.stride
        if self.grid * self.stride != image_size:
            raise SkinfreeError(f"image size {image_size} is not a multiple of the patch size {self.stride}")

    def blocks_list(self) -> list[nn.Module]:
        return list(self.vit.blocks)

    def always_trained(self) -> list[nn.Module]:
        return [self.vit.norm]

    def load_weights(self, path: str) -> None:
        load_vit_weights(self.vit, self.grid, path)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) in [0, 1] -> (N, grid*grid, dim) patch tokens (class token dropped)."""
        vit = self.vit
        blocks = list(vit.blocks)
        # Blocks that are all frozen run without building an autograd graph (saves time and memory).
        n_frozen = 0
        for b in blocks:
            if any(p.requires_grad for p in b.parameters()):
                break
            n_frozen += 1
        prefix_frozen = not any(p.requires_grad for p in
                                [vit.cls_token, vit.pos_embed, *vit.patch_embed.parameters()])
        with torch.set_grad_enabled(torch.is_grad_enabled() and not (prefix_frozen and n_frozen > 0)):
            h = vit.patch_embed(self.norm_in(x))
            h = vit._pos_embed(h)
            h = vit.norm_pre(h)
            for b in blocks[:n_frozen]:
                h = b(h)
        for b in blocks[n_frozen:]:
            h = b(h)
        h = vit.norm(h)
        return h[:, vit.num_prefix_tokens:]


class ResNetEncoder(Encoder):
    """ResNet-50 (timm, ImageNet layout) up to its stride-16 stage (``layer3``, 1024 channels),
    projected by a 1x1 conv to ``resnet_dim`` tokens. BatchNorm keeps its stored statistics."""

    def __init__(self, cfg: EncoderConfig, image_size: int) -> None:
        super().__init__()
        import timm

        net = timm.create_model("resnet50", pretrained=False, num_classes=0)
        self.stem = nn.Sequential(net.conv1, net.bn1, net.act1, net.maxpool)
        self.layer1, self.layer2, self.layer3 = net.layer1, net.layer2, net.layer3
        self.proj = nn.Conv2d(1024, cfg.resnet_dim, 1)
        self.norm_in = _InputNorm(cfg.input_norm)
        self.dim = cfg.resnet_dim
        self.stride = 16
        self.grid = image_size // 16
        if self.grid * 16 != image_size:
            raise SkinfreeError(f"image size {image_size} is not a multiple of the ResNet stride 16")

    def blocks_list(self) -> list[nn.Module]:
        return [*self.layer1, *self.layer2, *self.layer3]

    def load_weights(self, path: str) -> None:
        load_resnet_weights(self, path)

    def always_trained(self) -> list[nn.Module]:
        return [self.proj]

    def train(self, mode: bool = True) -> "ResNetEncoder":
        super().train(mode)
        for m in self.modules():
            if isinstance(m, nn.BatchNorm2d):
                m.eval()
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) in [0, 1] -> (N, (H/16)*(W/16), resnet_dim) tokens."""
        h = self.stem(self.norm_in(x))
        h = self.layer3(self.layer2(self.layer1(h)))
        h = self.proj(h)
        return h.flatten(2).transpose(1, 2)


_warned_random_init = False


def build_encoder(cfg: EncoderConfig, image_size: int, load_pretrained: bool = True) -> Encoder:
    """Build the encoder, load ``cfg.weights`` when given (and asked), and apply the freezing.

    Without a weights file the encoder starts from random init and a warning says so once per process, and
    all of it trains whatever ``trainable_blocks`` says: frozen random blocks would cripple the network.
    ``load_pretrained=False`` is for rebuilding a trained network whose weights come from a checkpoint.
    """
    global _warned_random_init
    enc: Encoder = ViTEncoder(cfg, image_size) if cfg.arch == "vit" else ResNetEncoder(cfg, image_size)
    if load_pretrained:
        if cfg.weights:
            enc.load_weights(cfg.weights)
        elif not _warned_random_init:
            _warned_random_init = True
            log.warning("no pretrained encoder weights given (model.encoder.weights): the %s encoder starts from "
                        "random init%s", cfg.arch, ", and all of it trains (model.encoder.trainable_blocks applies "
                        "to pretrained weights)" if cfg.trainable_blocks >= 0 else "")
    enc.set_trainable(cfg.trainable_blocks)  # checks the count either way
    if not cfg.weights:
        enc.set_trainable(-1)
    return enc

