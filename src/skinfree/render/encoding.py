"""The linear RGB rescaling of positions and normals (paper §3.1, "RGB(.)")."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable

import numpy as np
import torch

from skinfree.errors import SkinfreeError


def encode_normals(n):
    """Unit normals in [-1, 1] -> RGB in [0, 1]: ``(n + 1) / 2``."""
    return (n + 1.0) / 2.0


def decode_normals(rgb, normalize: bool = False, dim: int = -1):
    """Inverse of :func:`encode_normals`; ``normalize`` rescales to unit length along ``dim`` (interpolated
    pixels of a normal image are not unit)."""
    n = rgb * 2.0 - 1.0
    if normalize:
        if torch.is_tensor(n):
            n = n / n.norm(dim=dim, keepdim=True).clamp_min(1e-12)
        else:
            n = n / np.maximum(np.linalg.norm(n, axis=dim, keepdims=True), 1e-12)
    return n


def _axis_shape(x, dim: int) -> tuple[int, ...]:
    shape = [1] * x.ndim
    shape[dim] = 3
    return tuple(shape)


@dataclass
class PositionEncoding:
    """Linear map of positions (metres, normalised body frame) to RGB: ``(p - lo) / (hi - lo)``.

    Fixed per dataset (computed once from the training split, stored with the render cache) and shared by
    garment and body images, so both speak one coordinate system. Values are not clamped: a test pose
    beyond the training bounds encodes slightly outside [0, 1] and still decodes exactly.

    Attributes:
        lo: (3,) float64 position mapped to 0.
        hi: (3,) float64 position mapped to 1.
    """

    lo: np.ndarray
    hi: np.ndarray

    def __post_init__(self) -> None:
        self.lo = np.asarray(self.lo, dtype=np.float64).reshape(3)
        self.hi = np.asarray(self.hi, dtype=np.float64).reshape(3)
        if not (np.isfinite(self.lo).all() and np.isfinite(self.hi).all() and (self.hi > self.lo).all()):
            raise SkinfreeError(f"position encoding bounds must be finite with hi > lo, got {self.lo}, {self.hi}")

    @property
    def scale(self) -> np.ndarray:
        """(3,) metres per unit of encoded value."""
        return self.hi - self.lo

    def _params(self, x, dim: int):
        shape = _axis_shape(x, dim)
        if x.shape[dim] != 3:
            raise SkinfreeError(f"positions must have 3 channels along dim {dim}, got shape {tuple(x.shape)}")
        if torch.is_tensor(x):
            dt = x.dtype if x.dtype.is_floating_point else torch.float32
            lo = torch.as_tensor(self.lo, dtype=dt, device=x.device).view(shape)
            sc = torch.as_tensor(self.scale, dtype=dt, device=x.device).view(shape)
        else:
            lo, sc = self.lo.reshape(shape), self.scale.reshape(shape)
        return lo, sc

    def encode(self, p, dim: int = -1):
        """Positions (..., 3, ...) in metres -> RGB (same shape); ``dim`` is the xyz axis."""
        lo, sc = self._params(p, dim)
        return (p - lo) / sc

    def decode(self, rgb, dim: int = -1):
        """RGB (..., 3, ...) -> positions in metres; ``dim`` is the channel axis (e.g. -3 for images)."""
        lo, sc = self._params(rgb, dim)
        return rgb * sc + lo

    @classmethod
    def from_vertices(
        cls, vertices: np.ndarray | torch.Tensor | Iterable, margin: float = 0.05, isotropic: bool = True
    ) -> "PositionEncoding":
        """Bounds enclosing ``vertices`` (an (..., 3) array or an iterable of them) plus ``margin``.

        Args:
            margin: padding on each side as a fraction of the largest extent.
            isotropic: one scale for all axes (a cube), so an RGB error means the same distance on every
                axis; otherwise each axis is stretched to [0, 1] on its own.
        """
        arrays = [vertices] if (torch.is_tensor(vertices) or isinstance(vertices, np.ndarray)) else list(vertices)
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for a in arrays:
            a = a.detach().cpu().numpy() if torch.is_tensor(a) else np.asarray(a)
            a = a.reshape(-1, 3).astype(np.float64)
            if len(a) == 0:
                continue
            if not np.isfinite(a).all():
                raise SkinfreeError("cannot compute position bounds: vertices hold non-finite values")
            lo = np.minimum(lo, a.min(0))
            hi = np.maximum(hi, a.max(0))
        if not np.isfinite(lo).all():
            raise SkinfreeError("cannot compute position bounds from no vertices")
        ext = hi - lo
        big = float(ext.max())
        if big <= 0:
            raise SkinfreeError("cannot compute position bounds: all vertices coincide")
        centre = (lo + hi) / 2
        half = np.full(3, big / 2) if isotropic else np.maximum(ext / 2, 1e-3 * big)
        pad = margin * big
        return cls(centre - half - pad, centre + half + pad)

    def to_dict(self) -> dict:
        return {"lo": self.lo.tolist(), "hi": self.hi.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "PositionEncoding":
        try:
            return cls(np.array(d["lo"]), np.array(d["hi"]))
        except (KeyError, TypeError, ValueError) as e:
            raise SkinfreeError(f"not a position encoding ({type(e).__name__}: {e})") from None
