"""A small z-buffer for pictures and videos: orthographic views of whole meshes, shaded per pixel.

matplotlib's painter's algorithm (``meshplot.draw_meshes``) costs ~0.6 s per body+garment panel, too slow
for videos; this rasteriser does the same views in tens of milliseconds. It is for display only (the
method's exact rasteriser lives in ``skinfree.render.raster``).
"""

from __future__ import annotations

import math

import numpy as np
import torch

from skinfree.geometry import mesh
from skinfree.render.raster import nearest_fragments, pixel_spans
from skinfree.viz.meshplot import VIEWS

_CHUNK = 3_000_000  # (triangle, pixel) candidates evaluated at once


def rasterize(xy: np.ndarray, depth: np.ndarray, faces: np.ndarray, height: int, width: int):
    """Nearest triangle and barycentrics per pixel centre.

    Args:
        xy: (N, 2) vertex positions in pixels (x right, y down; pixel (i, j) has centre (j + .5, i + .5)).
        depth: (N,) distance from the viewer (smaller is nearer), any unit.
        faces: (F, 3) triangles (two-sided).
        height, width: image size in pixels.

    Returns:
        face: (H, W) int64 triangle index, -1 on background.
        bary: (H, W, 3) float32 barycentric weights of the corners ``faces[face]``, zero on background.
        zimg: (H, W) float32 interpolated depth, +inf on background.
    """
    h, w = int(height), int(width)
    xy = torch.as_tensor(np.asarray(xy, np.float32))
    z = torch.as_tensor(np.asarray(depth, np.float32))
    f = torch.as_tensor(np.asarray(faces, np.int64))
    face_img = torch.full((h * w,), -1, dtype=torch.int64)
    bary_img = torch.zeros(h * w, 3, dtype=torch.float32)
    z_img = torch.full((h * w,), math.inf, dtype=torch.float32)
    tris = _Triangles.of(xy, z, f, h, w) if len(f) else None
    if tris is not None:
        zbuf = torch.full((h * w,), torch.iinfo(torch.int64).max, dtype=torch.int64)
        for pix, _, bc, t, d in nearest_fragments(zbuf, tris.chunks(), tris.candidates):
            face_img[pix] = tris.fid[t]
            bary_img[pix] = bc
            z_img[pix] = d
    return face_img.view(h, w).numpy(), bary_img.view(h, w, 3).numpy(), z_img.view(h, w).numpy()


class _Triangles:
    """The triangles that may cover a pixel centre, set up for :func:`nearest_fragments`: each one's first
    corner ``a`` (K, 2), the map ``m`` (K, 4) from a pixel's offset to it to the barycentrics of the other two
    corners, its pixel box (``j0``, ``i0``, ``nx`` columns, ``count`` pixels), its corners' depths ``zt`` (K, 3)
    and its face id ``fid`` (K,); depths are quantised into ``dbits`` high bits of a key over ``fbits`` of id."""

    def __init__(self, **fields) -> None:
        self.__dict__.update(fields)

    @classmethod
    def of(cls, xy: torch.Tensor, z: torch.Tensor, f: torch.Tensor, h: int, w: int) -> "_Triangles | None":
        """The set-up of triangles ``f`` (F, 3) over vertices at pixels ``xy`` (N, 2) with depths ``z`` (N,) in an
        ``h`` x ``w`` image; None where no triangle covers a pixel centre's box."""
        p = xy[f]  # (F, 3, 2)
        a, b, c = p[:, 0], p[:, 1], p[:, 2]
        u, v = b - a, c - a
        area = u[:, 0] * v[:, 1] - u[:, 1] * v[:, 0]
        j0, j1, i0, i1 = pixel_spans(p, h, w)
        nx = (j1 - j0 + 1).clamp_min(0)
        count = nx * (i1 - i0 + 1).clamp_min(0)
        keep = (count > 0) & (area.abs() > 1e-12)
        fid = torch.nonzero(keep).squeeze(1)
        if len(fid) == 0:
            return None
        a, u, v, area, j0, i0, nx, count = a[fid], u[fid], v[fid], area[fid], j0[fid], i0[fid], nx[fid], count[fid]
        zt = z[f[fid]]
        # (pixel - a) -> barycentrics (l1, l2) of corners b, c
        m = torch.stack([v[:, 1] / area, -v[:, 0] / area, -u[:, 1] / area, u[:, 0] / area], 1)
        zlo, zhi = float(zt.min()), float(zt.max())
        fbits = max(1, math.ceil(math.log2(len(f) + 1)))
        dbits = 62 - fbits
        return cls(a=a, m=m, j0=j0, i0=i0, nx=nx, count=count, zt=zt, fid=fid, w=w, zlo=zlo, fbits=fbits,
                   dbits=dbits, zscale=(2**dbits - 2) / max(zhi - zlo, 1e-12), starts=torch.cumsum(count, 0) - count)

    def chunks(self) -> list[tuple[int, int]]:
        """Ranges of triangles of about ``_CHUNK`` candidate fragments each (at least one triangle)."""
        csum = self.starts + self.count
        bounds = [0]
        while bounds[-1] < len(self.fid):
            nxt = int(torch.searchsorted(csum, int(self.starts[bounds[-1]]) + _CHUNK, right=True))
            bounds.append(max(nxt, bounds[-1] + 1))
        return list(zip(bounds[:-1], bounds[1:]))

    def candidates(self, s: int, e: int) -> tuple[torch.Tensor, ...]:
        """The fragments of triangles ``s:e`` whose pixel centre lies inside: flat pixel, key, barycentrics
        (K, 3), triangle (index into :attr:`fid`) and interpolated depth."""
        cnt, nx = self.count[s:e], self.nx
        t = torch.repeat_interleave(torch.arange(s, e), cnt)
        k = torch.arange(int(cnt.sum())) - torch.repeat_interleave(self.starts[s:e] - self.starts[s], cnt)
        q = torch.div(k, nx[t], rounding_mode="floor")
        col = self.j0[t] + (k - q * nx[t])
        row = self.i0[t] + q
        dx = col.to(torch.float32) + 0.5 - self.a[t, 0]
        dy = row.to(torch.float32) + 0.5 - self.a[t, 1]
        mt = self.m[t]
        l1 = dx * mt[:, 0] + dy * mt[:, 1]
        l2 = dx * mt[:, 2] + dy * mt[:, 3]
        l0 = 1.0 - l1 - l2
        inside = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        t, row, col = t[inside], row[inside], col[inside]
        bc = torch.stack([l0[inside], l1[inside], l2[inside]], 1)
        d = (bc * self.zt[t]).sum(1)
        key = (((d - self.zlo) * self.zscale).clamp(0, 2**self.dbits - 2).to(torch.int64) << self.fbits) | self.fid[t]
        return row * self.w + col, key, bc, t, d


def vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(N, 3) float32 unit area-weighted vertex normals ((0, 0, 1) for vertices on no triangle)."""
    n = mesh.vertex_normals(np.asarray(vertices, np.float64), faces, eps=1e-20, default=(0.0, 0.0, 1.0))
    return n.astype(np.float32)


class OrthoView:
    """A fixed orthographic framing of one of ``meshplot.VIEWS`` into an image of ``height`` x ``width``.

    ``lo``/``hi`` are the (screen-x, screen-y) bounds, metres, that must fit (with ``pad`` margin).
    """

    def __init__(self, view: str, lo: np.ndarray, hi: np.ndarray, height: int, width: int, pad: float = 0.04):
        if view not in VIEWS:
            raise ValueError(f"unknown view {view!r} (known: {sorted(VIEWS)})")
        self.view, self.height, self.width = view, int(height), int(width)
        self.sx, self.sy, self.sz = (np.asarray(a, np.float64) for a in VIEWS[view])
        lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        ext = np.maximum(hi - lo, 1e-6)
        self.scale = min(self.width * (1 - 2 * pad) / ext[0], self.height * (1 - 2 * pad) / ext[1])
        self.center = (lo + hi) / 2
        light = self.sz * 0.8 + self.sy * 0.4 + self.sx * 0.2
        self.light = light / np.linalg.norm(light)

    @staticmethod
    def bounds(view: str, points: list[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) screen bounds, metres, of point arrays of any shape (..., 3) in ``view``."""
        sx, sy, _ = VIEWS[view]
        m = np.stack([sx, sy], 1)
        lo = np.full(2, np.inf)
        hi = np.full(2, -np.inf)
        for p in points:
            q = np.asarray(p, np.float64).reshape(-1, 3) @ m
            lo, hi = np.minimum(lo, q.min(0)), np.maximum(hi, q.max(0))
        return lo, hi

    def project(self, vertices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel coordinates and (N,) depth of (N, 3) world points."""
        v = np.asarray(vertices, np.float64)
        x = (v @ self.sx - self.center[0]) * self.scale + self.width / 2
        y = (self.center[1] - v @ self.sy) * self.scale + self.height / 2
        return np.stack([x, y], 1), -(v @ self.sz)

    def raster(self, vertices: np.ndarray, faces: np.ndarray, cull_back: bool = False) -> "Raster":
        """Rasterise one mesh (vertices (N,3) metres, faces (F,3)) in this view.

        ``cull_back`` drops triangles facing away from the viewer; only for closed meshes (the body), whose
        orientation is taken from the sign of their volume so either winding works.
        """
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        nrm = vertex_normals(v, f)
        if cull_back:
            fn = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
            outward = 1.0 if np.einsum("ij,ij->", fn, v[f[:, 0]]) >= 0 else -1.0
            f = f[(fn @ self.sz) * outward > 0]
        xy, depth = self.project(v)
        face, bary, z = rasterize(xy, depth, f, self.height, self.width)
        return Raster(f, nrm, face, bary, z)

    def render(self, layers: list[tuple["Raster", np.ndarray]], ambient: float | list[float] = 0.3) -> np.ndarray:
        """Nearest-wins picture of rasters [(raster, colours: rgb (3,) or per-vertex (N,3), in [0, 1])].

        Two-sided Lambert shading ``ambient + (1 - ambient) |n . light|`` of interpolated vertex normals
        times interpolated colours; white background. ``ambient`` may be one value per layer.
        Returns (H, W, 3) uint8.
        """
        amb = [ambient] * len(layers) if np.isscalar(ambient) else list(ambient)
        best = layers[0][0].depth.ravel().copy()
        who = np.zeros(best.shape, np.int8)
        for k, (r, _) in enumerate(layers[1:], 1):
            d = r.depth.ravel()
            nearer = d < best
            best[nearer] = d[nearer]
            who[nearer] = k
        covered = np.isfinite(best)
        out = np.full((self.height * self.width, 3), 255, np.uint8)
        light = self.light.astype(np.float32)
        for k, (r, colors) in enumerate(layers):
            idx = np.flatnonzero(covered & (who == k))
            tri = r.faces[r.face.ravel()[idx]]
            bc = r.bary.reshape(-1, 3)[idx][:, :, None]
            n = (r.normals[tri] * bc).sum(1)
            n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
            shade = amb[k] + (1 - amb[k]) * np.abs(n @ light)
            col = np.asarray(colors, np.float32)
            c = col[None, :] if col.ndim == 1 else (col[tri] * bc).sum(1)
            out[idx] = np.clip(c * shade[:, None] * 255 + 0.5, 0, 255).astype(np.uint8)
        return out.reshape(self.height, self.width, 3)


class Raster:
    """One mesh rasterised in an :class:`OrthoView`: triangle id, barycentrics and depth per pixel."""

    def __init__(self, faces, normals, face, bary, depth) -> None:
        self.faces, self.normals, self.face, self.bary, self.depth = faces, normals, face, bary, depth
