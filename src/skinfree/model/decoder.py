"""Image decoder: token grid -> residual conv blocks -> x2 transposed convolutions -> 3 channels."""

from __future__ import annotations

import math

import torch
from torch import nn

from skinfree.model.config import DecoderConfig

# Without autograd the decoder runs a few images at a time, so that their widest activation (the last stage's
# C x H x W floats) stays in the cache: the CPU config's networks take 0.94x the time of one batch at 32 images
# per call, one thread (benchmarks/bench_model.py). Training keeps the batch whole.
INFER_CHUNK_BYTES = 8 << 20


class ResBlock(nn.Module):
    """Two 3x3 convolutions with GroupNorm and GELU, added to the input."""

    def __init__(self, c: int, groups: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            nn.GroupNorm(groups, c), nn.GELU(), nn.Conv2d(c, c, 3, padding=1),
            nn.GroupNorm(groups, c), nn.GELU(), nn.Conv2d(c, c, 3, padding=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class PixelSkip(nn.Module):
    """Pixel-aligned inputs (N, C_in, H, W) -> (N, C, H, W) full-resolution features for the last stage."""

    def __init__(self, c_in: int, c: int, groups: int) -> None:
        super().__init__()
        self.body = nn.Sequential(nn.Conv2d(c_in, c, 3, padding=1), nn.GroupNorm(groups, c), nn.GELU(),
                                  nn.Conv2d(c, c, 3, padding=1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.body(x)


class Decoder(nn.Module):
    """(N, M, D) tokens on a g x g grid -> (N, 3, g*stride, g*stride) residual image.

    The last convolution starts at zero, so an untrained network returns its input template image
    exactly (the "copy the template" baseline) and training improves on it from the first step. With
    ``cfg.skip_channels`` the last stage also sees full-resolution features of ``pixels`` (N, skip_in, H, W).
    """

    def __init__(self, dim: int, grid: int, stride: int, cfg: DecoderConfig, skip_in: int = 15) -> None:
        super().__init__()
        self.grid = grid
        self.stride = stride
        c = cfg.channels
        layers: list[nn.Module] = [nn.Conv2d(dim, c, 1)]
        layers += [ResBlock(c, cfg.groups) for _ in range(cfg.res_blocks)]
        for _ in range(int(round(math.log2(stride)))):
            c2 = max(cfg.min_channels, c // 2)
            layers += [nn.GroupNorm(cfg.groups, c), nn.GELU(), nn.ConvTranspose2d(c, c2, 4, stride=2, padding=1)]
            c = c2
        layers += [nn.GroupNorm(cfg.groups, c), nn.GELU()]
        self.body = nn.Sequential(*layers)
        self.skip: PixelSkip | None = None
        if cfg.skip_channels:
            self.skip = PixelSkip(skip_in, cfg.skip_channels, cfg.groups)
            self.fuse = nn.Sequential(nn.Conv2d(c + cfg.skip_channels, c, 3, padding=1), nn.GroupNorm(cfg.groups, c),
                                      nn.GELU())
        self.out = nn.Conv2d(c, 3, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def _decode(self, x: torch.Tensor, pixels: torch.Tensor | None) -> torch.Tensor:
        y = self.body(x)
        if self.skip is not None:
            if pixels is None:
                raise ValueError("this decoder has a pixel path: pass the pixel-aligned inputs")
            y = self.fuse(torch.cat([y, self.skip(pixels)], 1))
        return self.out(y)

    def forward(self, tokens: torch.Tensor, pixels: torch.Tensor | None = None) -> torch.Tensor:
        n, m, d = tokens.shape
        x = tokens.transpose(1, 2).reshape(n, d, self.grid, self.grid)
        chunk = max(1, INFER_CHUNK_BYTES // (4 * self.out.in_channels * (self.grid * self.stride) ** 2))
        if torch.is_grad_enabled() or n <= chunk:
            return self._decode(x, pixels)
        parts = pixels.split(chunk) if pixels is not None else [None] * len(x.split(chunk))
        return torch.cat([self._decode(part, px) for part, px in zip(x.split(chunk), parts)])
