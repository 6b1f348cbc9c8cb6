"""Pose-conditioned feature refinement (paper §3.2): garment tokens attend to body tokens."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from skinfree.errors import SkinfreeError


class Attention(nn.Module):
    """Multi-head attention of queries ``x`` (N, M, D) over a context (N, L, D) (self-attention
    when no context is given)."""

    def __init__(self, dim: int, num_heads: int) -> None:
        super().__init__()
        if dim % num_heads:
            raise SkinfreeError(f"token width {dim} is not divisible by {num_heads} attention heads")
        self.h = num_heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, context: torch.Tensor | None = None,
                pos: torch.Tensor | None = None) -> torch.Tensor:
        """``pos`` (M, D) is added to the queries' and keys' inputs (needs M == L)."""
        c = x if context is None else context
        n, m, d = x.shape
        if pos is None:
            q = self.q(x)
            k, v = self.kv(c).chunk(2, dim=-1)
        else:
            q = self.q(x + pos)
            wk, wv = self.kv.weight.chunk(2, dim=0)
            bk, bv = self.kv.bias.chunk(2, dim=0)
            k, v = F.linear(c + pos, wk, bk), F.linear(c, wv, bv)
        q = q.view(n, m, self.h, d // self.h).transpose(1, 2)
        k = k.view(n, c.shape[1], self.h, d // self.h).transpose(1, 2)
        v = v.view(n, c.shape[1], self.h, d // self.h).transpose(1, 2)
        y = F.scaled_dot_product_attention(q, k, v)
        return self.proj(y.transpose(1, 2).reshape(n, m, d))


class RefineBlock(nn.Module):
    """Pre-norm residual block: cross-attention garment->body, self-attention, MLP.

    With ``body_attention=False`` the cross-attention is replaced by adding (a linear map of) the
    body features to the garment features token by token (the paper's "w/o Body Attn." ablation).
    """

    def __init__(self, dim: int, num_heads: int, mlp_ratio: float = 4.0, body_attention: bool = True) -> None:
        super().__init__()
        self.body_attention = body_attention
        self.norm_g = nn.LayerNorm(dim, eps=1e-6)
        self.norm_b = nn.LayerNorm(dim, eps=1e-6)
        self.cross = Attention(dim, num_heads) if body_attention else nn.Linear(dim, dim)
        self.norm1 = nn.LayerNorm(dim, eps=1e-6)
        self.attn = Attention(dim, num_heads)
        self.norm2 = nn.LayerNorm(dim, eps=1e-6)
        hidden = int(dim * mlp_ratio)
        self.mlp = nn.Sequential(nn.Linear(dim, hidden), nn.GELU(), nn.Linear(hidden, dim))

    def forward(self, g: torch.Tensor, b: torch.Tensor, pos: torch.Tensor | None = None) -> torch.Tensor:
        """Garment tokens (N, M, D), body tokens (N, L, D) -> refined garment tokens (N, M, D);
        ``pos`` (M, D): optional position code of the cross-attention."""
        if self.body_attention:
            g = g + self.cross(self.norm_g(g), self.norm_b(b), pos)
        else:
            if b.shape != g.shape:
                raise SkinfreeError("adding body features needs body and garment token grids of one size")
            g = g + self.cross(self.norm_b(b))
        g = g + self.attn(self.norm1(g))
        return g + self.mlp(self.norm2(g))


def sincos_2d(grid: int, dim: int) -> torch.Tensor:
    """(grid*grid, dim) fixed sin-cos code of a square token grid, row-major (dim divisible by 4)."""
    if dim % 4:
        raise SkinfreeError(f"a 2D sin-cos code needs a token width divisible by 4, got {dim}")
    freq = 1.0 / (10000 ** (torch.arange(dim // 4, dtype=torch.float32) / (dim // 4)))
    ys, xs = torch.meshgrid(torch.arange(grid, dtype=torch.float32), torch.arange(grid, dtype=torch.float32),
                            indexing="ij")
    parts = [f(c.reshape(-1, 1) * freq) for c in (ys, xs) for f in (torch.sin, torch.cos)]
    return torch.cat(parts, dim=1)


class Refiner(nn.Module):
    """K refinement blocks; body tokens condition every block and are not themselves updated.

    ``grid`` > 0 turns on the cross-attention position code (:func:`sincos_2d`) for a grid x grid of tokens.
    """

    def __init__(self, dim: int, num_blocks: int, num_heads: int, mlp_ratio: float, body_attention: bool,
                 grid: int = 0) -> None:
        super().__init__()
        self.blocks = nn.ModuleList(RefineBlock(dim, num_heads, mlp_ratio, body_attention)
                                    for _ in range(num_blocks))
        self.norm = nn.LayerNorm(dim, eps=1e-6)
        self.register_buffer("pos", sincos_2d(grid, dim) if grid > 0 else None, persistent=False)

    def forward(self, g: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        if self.pos is not None and (g.shape[1] != self.pos.shape[0] or b.shape[1] != self.pos.shape[0]):
            raise SkinfreeError(f"the cross-attention position code is for {self.pos.shape[0]} tokens, got "
                                f"{g.shape[1]} garment and {b.shape[1]} body tokens")
        for blk in self.blocks:
            g = blk(g, b, self.pos)
        return self.norm(g)
