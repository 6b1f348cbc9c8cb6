"""Exact z-buffer rasterisation of a fixed template mesh (computed once per template, cached to disk).

For every view and pixel it records the nearest triangle whose closed interior contains the pixel centre
(j + 0.5, i + 0.5) and that pixel's perspective-correct barycentric coordinates. Everything rendered later
(garment and body images of any deformation) is a per-pixel weighted sum of three vertex attributes through
this fixed map, so the silhouette never changes (paper §3.1).

Method: edge functions evaluated on each triangle's pixel bounding box, in float64; depth and triangle id
packed into one int64 so a single ``scatter_reduce(amin)`` resolves visibility (ties at equal depth go to
the lower triangle id). Triangles are two-sided.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Iterator

import numpy as np
import torch

from skinfree.errors import SkinfreeError
from skinfree.geometry.mesh import vertex_normals
from skinfree.io import atomic_save_npz, load_npz
from skinfree.render.cameras import Camera, cameras_from_dicts, cameras_to_dicts

RASTER_FORMAT = "skinfree-template-raster"
RASTER_VERSION = 2  # 2: stores the template vertices

# Candidate (triangle, pixel) pairs evaluated at once; bounds the memory of one pass (~100 B per pair).
_CHUNK = 4_000_000
# A triangle is degenerate if its area is below this fraction of its longest edge squared.
_DEGENERATE_REL_AREA = 1e-10


class DegenerateTriangleWarning(UserWarning):
    """Some triangles of a mesh had zero area or repeated corners and were left out of the raster."""


@dataclass
class TemplateRaster:
    """The fixed per-pixel triangle map of one template mesh seen by a set of cameras.

    Attributes:
        pix_to_face: (V, H, W) int64 triangle index into ``faces`` covering each pixel, -1 for background.
        bary: (V, H, W, 3) float32 perspective-correct barycentric weights of the pixel centre with respect
            to the corners ``faces[pix_to_face]`` (in that order); zero on background.
        cameras: the V cameras, in view order.
        num_vertices: N, the vertex count of the template topology.
        faces: (F, 3) int64 triangles of the template (degenerate ones included but never referenced).
        vertices: (N, 3) float32 the rasterised template mesh (metres, camera world frame); needed by
            :attr:`visibility` and :meth:`vertex_samples`.
        meta: free-form JSON-able information (e.g. a fingerprint of the source mesh).
    """

    pix_to_face: torch.Tensor
    bary: torch.Tensor
    cameras: list[Camera]
    num_vertices: int
    faces: torch.Tensor
    vertices: torch.Tensor | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.pix_to_face = torch.as_tensor(self.pix_to_face).to(torch.int64)
        self.bary = torch.as_tensor(self.bary).to(torch.float32)
        self.faces = torch.as_tensor(self.faces).to(torch.int64)
        self.num_vertices = int(self.num_vertices)
        if self.vertices is not None:
            self.vertices = torch.as_tensor(self.vertices).to(torch.float32)
            if self.vertices.shape != (self.num_vertices, 3):
                raise SkinfreeError("inconsistent template raster (vertices and num_vertices disagree)")
        v, h, w = self.pix_to_face.shape
        if self.bary.shape != (v, h, w, 3) or len(self.cameras) != v:
            raise SkinfreeError("inconsistent template raster (pix_to_face, bary and cameras disagree)")
        if self.pix_to_face.max() >= len(self.faces):
            raise SkinfreeError("template raster references triangles beyond its faces")

    @property
    def num_views(self) -> int:
        return int(self.pix_to_face.shape[0])

    @property
    def height(self) -> int:
        return int(self.pix_to_face.shape[1])

    @property
    def width(self) -> int:
        return int(self.pix_to_face.shape[2])

    @property
    def view_names(self) -> list[str]:
        return [c.name for c in self.cameras]

    @property
    def mask(self) -> torch.Tensor:
        """(V, H, W) bool silhouette of the template."""
        return self.pix_to_face >= 0

    @cached_property
    def _lookup(self) -> tuple[torch.Tensor, torch.Tensor]:
        v, h, w = self.pix_to_face.shape
        n = self.num_vertices
        best_pix = torch.full((v, n), -1, dtype=torch.int64)
        best_w = torch.zeros(v, n, dtype=torch.float32)
        pix_bits = max(1, math.ceil(math.log2(h * w + 1)))
        for s in range(v):
            flat = self.pix_to_face[s].reshape(-1)
            pix = torch.nonzero(flat >= 0).squeeze(1)
            if len(pix) == 0:
                continue
            vid = self.faces[flat[pix]].reshape(-1)  # (P*3,)
            wt = self.bary[s].reshape(-1, 3)[pix].reshape(-1).to(torch.float64)
            # Pack (weight, pixel) so one amax picks the largest weight, ties to the larger pixel index.
            key = (torch.round(wt * 2**30).to(torch.int64) << pix_bits) | pix.repeat_interleave(3)
            best = torch.full((n,), -1, dtype=torch.int64).scatter_reduce(0, vid, key, "amax")
            seen = best >= 0
            best_pix[s, seen] = best[seen] & ((1 << pix_bits) - 1)
            # Exact stored weight of the chosen pixel (the packed one is rounded).
            bp = best_pix[s, seen]
            corners = self.faces[flat[bp]]  # (n_seen, 3)
            which = (corners == torch.nonzero(seen).squeeze(1)[:, None]).to(torch.float32)
            best_w[s, seen] = (self.bary[s].reshape(-1, 3)[bp] * which).sum(1)
        best_pix[best_w <= 0] = -1
        best_w[best_w <= 0] = 0
        return best_pix, best_w

    def vertex_pixel_lookup(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The covered pixel where each vertex weighs most, in each view.

        Returns:
            pixel: (V, N) int64 flat pixel index ``i * W + j`` of the covered pixel whose barycentric
                weight on that vertex is largest, -1 where the vertex is a corner of no covered pixel's
                triangle.
            weight: (V, N) float32 that largest weight in (0, 1] (1: the pixel value is exactly the vertex's
                attribute), 0 where there is none.
        """
        return self._lookup

    @cached_property
    def _taps(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        if self.vertices is None:
            raise SkinfreeError("this template raster has no vertices (rebuild it with rasterize_template)")

        v = self.vertices.to(torch.float64)
        nrm = vertex_normals(v, self.faces)
        nv, h, w = self.pix_to_face.shape
        taps = torch.zeros(nv, self.num_vertices, 4, dtype=torch.int64)
        tap_w = torch.zeros(nv, self.num_vertices, 4, dtype=torch.float32)
        quality = torch.zeros(nv, self.num_vertices, dtype=torch.float32)
        for s, cam in enumerate(self.cameras):
            flat = self.pix_to_face[s].reshape(-1)
            bary = self.bary[s].reshape(-1, 3).to(torch.float64)
            covered = flat >= 0
            surf = (bary[:, :, None] * v[self.faces[flat.clamp_min(0)]]).sum(1)  # (H*W, 3) surface points
            uv, z = cam.project(v)
            x, y = uv[:, 0] - 0.5, uv[:, 1] - 0.5
            j0, i0 = torch.floor(x), torch.floor(y)
            a, b = x - j0, y - i0
            jj = torch.stack([j0, j0 + 1, j0, j0 + 1], 1).to(torch.int64)
            ii = torch.stack([i0, i0, i0 + 1, i0 + 1], 1).to(torch.int64)
            bw = torch.stack([(1 - a) * (1 - b), a * (1 - b), (1 - a) * b, a * b], 1)
            inside = (jj >= 0) & (jj < w) & (ii >= 0) & (ii < h) & (z > 0)[:, None]
            pix = (ii.clamp(0, h - 1) * w + jj.clamp(0, w - 1))
            # Same surface: the tap's surface point lies within two pixel footprints of the vertex
            # (rejects pixels showing an occluding layer or a surface across the silhouette).
            footprint = z.abs() / float(cam.K[0, 0])
            dist = (surf[pix] - v[:, None, :]).norm(dim=-1)
            ok = inside & covered[pix] & (dist <= 2.0 * footprint[:, None])
            raw = bw * ok
            cov = raw.sum(1)
            taps[s] = torch.where(ok, pix, torch.zeros_like(pix))
            tap_w[s] = (raw / cov.clamp_min(1e-12)[:, None]).to(torch.float32)
            view_dir = torch.from_numpy(cam.center)[None] - v
            cos = (nrm * view_dir).sum(1).abs() / view_dir.norm(dim=1).clamp_min(1e-12)
            quality[s] = (cov * cos).to(torch.float32)
        return taps, tap_w, quality

    def vertex_samples(self) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Where to read each vertex in each view: bilinear taps at the vertex's own projection.

        A tap (one of the four pixel centres around the projection) counts only if it is covered and shows
        the vertex's own surface: its template surface point lies within two pixel footprints of the vertex.
        Occluded vertices and vertices beyond the silhouette get no tap.

        Returns:
            taps: (V, N, 4) int64 flat pixel indices ``i * W + j``.
            tap_weight: (V, N, 4) float32 bilinear weights over the valid taps, summing to 1 (0 if none).
            quality: (V, N) float32 in [0, 1]: the valid share of the bilinear footprint times |cos| of the
                angle between the vertex normal and its viewing ray; 0 where the vertex is not visible.
        """
        return self._taps

    @property
    def visibility(self) -> torch.Tensor:
        """(V, N) bool: the vertex is visible in that view — its projection falls on covered pixels that
        show its own surface (see :meth:`vertex_samples`), so its value can be read from the images."""
        return self._taps[2] > 0

    def fingerprint(self) -> str:
        return str(self.meta.get("fingerprint", ""))

    def save(self, path: str | os.PathLike) -> None:
        """Write to ``path`` (``.npz``) atomically."""
        meta = dict(self.meta)
        meta.update(format=RASTER_FORMAT, version=RASTER_VERSION, num_vertices=self.num_vertices)
        arrays = dict(
            meta=np.array(json.dumps(meta)),
            cameras=np.array(json.dumps(cameras_to_dicts(self.cameras))),
            pix_to_face=self.pix_to_face.numpy().astype(np.int32),
            bary=self.bary.numpy(),
            faces=self.faces.numpy(),
        )
        if self.vertices is not None:
            arrays["vertices"] = self.vertices.numpy()
        atomic_save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "TemplateRaster":
        """Read a raster written by :meth:`save` (one-line error if it is not one)."""
        z = load_npz(path)
        try:
            meta = json.loads(str(z["meta"]))
            if meta.get("format") != RASTER_FORMAT or meta.get("version") != RASTER_VERSION:
                raise ValueError("wrong format or version")
            cams = cameras_from_dicts(json.loads(str(z["cameras"])))
            return cls(
                torch.from_numpy(z["pix_to_face"].astype(np.int64)),
                torch.from_numpy(z["bary"]),
                cams,
                int(meta["num_vertices"]),
                torch.from_numpy(z["faces"]),
                torch.from_numpy(z["vertices"]) if "vertices" in z else None,
                {k: v for k, v in meta.items() if k not in ("format", "version", "num_vertices")},
            )
        except (KeyError, ValueError, TypeError) as e:
            raise SkinfreeError(f"{path} is not a template raster ({e})") from None



def nearest_fragments(zbuf: torch.Tensor, chunks: list[tuple[int, int]], candidates) -> Iterator[tuple]:
    """The z-buffer's two passes over chunks of candidate fragments (so memory stays bounded per chunk).

    ``candidates(s, e)`` returns ``(pixel, key, *rest)`` tensors for triangles ``s:e``: flat pixel index and an
    int64 key (quantised depth in the high bits, face id in the low bits, so ties break by face). Pass one
    keeps the smallest key per pixel in ``zbuf`` (in place); pass two yields, per chunk, the fragments that
    won their pixel, every tensor masked alike. One chunk is computed once; more are recomputed in pass two.
    """
    kept = []
    for s, e in chunks:
        res = candidates(s, e)
        zbuf.scatter_reduce_(0, res[0], res[1], "amin")
        if len(chunks) == 1:
            kept.append(res)
    for n, (s, e) in enumerate(chunks):
        res = kept[n] if kept else candidates(s, e)
        win = res[1] == zbuf[res[0]]
        yield tuple(x[win] for x in res)


def pixel_spans(tri_xy: torch.Tensor, h: int, w: int) -> tuple[torch.Tensor, ...]:
    """Pixel column and row ranges (j0, j1, i0, i1), inclusive, int64 (F,), whose centres (k + 0.5) lie in the
    bounding box of each screen-space triangle ``tri_xy`` (F, 3, 2), clipped to an ``h`` x ``w`` image."""
    lo, hi = tri_xy.amin(1), tri_xy.amax(1)
    j0 = torch.ceil(lo[:, 0] - 0.5).clamp(0, w).to(torch.int64)
    j1 = torch.floor(hi[:, 0] - 0.5).clamp(-1, w - 1).to(torch.int64)
    i0 = torch.ceil(lo[:, 1] - 0.5).clamp(0, h).to(torch.int64)
    i1 = torch.floor(hi[:, 1] - 0.5).clamp(-1, h - 1).to(torch.int64)
    return j0, j1, i0, i1

def mesh_fingerprint(vertices: np.ndarray | torch.Tensor, faces: np.ndarray | torch.Tensor, *extra) -> str:
    """A short hash of a mesh (and any JSON-able ``extra``), to tell whether a cached raster is stale."""
    v = vertices.detach().cpu().numpy() if torch.is_tensor(vertices) else np.asarray(vertices)
    f = faces.detach().cpu().numpy() if torch.is_tensor(faces) else np.asarray(faces)
    h = hashlib.sha1()
    h.update(np.ascontiguousarray(v, dtype=np.float32).tobytes())
    h.update(np.ascontiguousarray(f, dtype=np.int64).tobytes())
    h.update(json.dumps(extra, sort_keys=True, default=str).encode())
    return h.hexdigest()[:16]


def check_mesh(vertices, faces, what: str = "mesh") -> tuple[torch.Tensor, torch.Tensor]:
    """Validate a mesh; return float64 (N, 3) vertices and int64 (F, 3) faces as torch tensors."""
    v = torch.as_tensor(np.asarray(vertices) if not torch.is_tensor(vertices) else vertices.detach().cpu())
    f = torch.as_tensor(np.asarray(faces) if not torch.is_tensor(faces) else faces.detach().cpu())
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] == 0:
        raise SkinfreeError(f"{what}: vertices must be a non-empty (N, 3) array, got {tuple(v.shape)}")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise SkinfreeError(f"{what}: faces must be a non-empty (F, 3) array, got {tuple(f.shape)}")
    if f.dtype.is_floating_point:
        raise SkinfreeError(f"{what}: faces must be integer indices")
    v, f = v.to(torch.float64), f.to(torch.int64)
    if not torch.isfinite(v).all():
        bad = int((~torch.isfinite(v).all(1)).sum())
        raise SkinfreeError(f"{what}: {bad} vertices hold non-finite coordinates")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise SkinfreeError(f"{what}: face indices must lie in [0, {v.shape[0]}), got [{int(f.min())}, {int(f.max())}]")
    return v, f


def degenerate_faces(vertices: torch.Tensor, faces: torch.Tensor) -> torch.Tensor:
    """(F,) bool: triangles with a repeated corner or (near) zero area relative to their size."""
    a, b, c = vertices[faces[:, 0]], vertices[faces[:, 1]], vertices[faces[:, 2]]
    area2 = torch.linalg.norm(torch.cross(b - a, c - a, dim=1), dim=1)
    longest = torch.stack([(b - a).norm(dim=1), (c - b).norm(dim=1), (a - c).norm(dim=1)], 1).amax(1)
    repeated = (faces[:, 0] == faces[:, 1]) | (faces[:, 1] == faces[:, 2]) | (faces[:, 0] == faces[:, 2])
    return repeated | (area2 <= _DEGENERATE_REL_AREA * longest**2) | (longest == 0)


def _rasterize_view(v: torch.Tensor, faces: torch.Tensor, face_ids: torch.Tensor, cam: Camera, near: float):
    """Returns pix_to_face (H, W) int64, bary (H, W, 3) float64 and the count of triangles cut by the near plane."""
    h, w = cam.height, cam.width
    uv, z = cam.project(v)
    tri = faces[face_ids]
    zt = z[tri]  # (F, 3)
    in_front = (zt > near).all(1)
    cut = int(((zt > near).any(1) & ~in_front).sum())
    tri, fid, zt = tri[in_front], face_ids[in_front], zt[in_front]
    p = uv[tri]  # (F, 3, 2)
    a, b, c = p[:, 0], p[:, 1], p[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok = area.abs() > 1e-14  # edge-on in this view: covers no pixel centre's interior
    j0, j1, i0, i1 = pixel_spans(p, h, w)
    nx = (j1 - j0 + 1).clamp_min(0)
    ny = (i1 - i0 + 1).clamp_min(0)
    count = torch.where(ok, nx * ny, torch.zeros_like(nx))
    keep = count > 0
    fid, zt, a, b, c, area = fid[keep], zt[keep], a[keep], b[keep], c[keep], area[keep]
    j0, i0, nx, count = j0[keep], i0[keep], nx[keep], count[keep]

    empty = torch.iinfo(torch.int64).max
    pix_to_face = torch.full((h * w,), -1, dtype=torch.int64)
    bary = torch.zeros(h * w, 3, dtype=torch.float64)
    if len(fid) == 0:
        return pix_to_face.view(h, w), bary.view(h, w, 3), cut

    # Per triangle, one row gathered per candidate: corner a, the linear maps from (pixel - a) to the
    # barycentrics of b and c (p = a + l1 (b - a) + l2 (c - a)), and the corners' inverse depths.
    u, wv = b - a, c - a
    ftab = torch.stack(
        [a[:, 0], a[:, 1], wv[:, 1] / area, -wv[:, 0] / area, -u[:, 1] / area, u[:, 0] / area,
         1 / zt[:, 0], 1 / zt[:, 1], 1 / zt[:, 2]], 1)
    itab = torch.stack([j0, i0, nx], 1)

    fbits = max(1, math.ceil(math.log2(int(faces.shape[0]) + 1)))
    dbits = 62 - fbits
    zlo, zhi = float(zt.min()), float(zt.max())
    zscale = (2**dbits - 2) / max(zhi - zlo, 1e-12)
    zbuf = torch.full((h * w,), empty, dtype=torch.int64)

    # Split triangles into chunks of bounded candidate count; two passes: depth test, then barycentrics.
    csum = torch.cumsum(count, 0)
    starts = torch.cat([torch.zeros(1, dtype=torch.int64), csum[:-1]])
    bounds = [0]
    while bounds[-1] < len(fid):
        lim = int(starts[bounds[-1]]) + _CHUNK
        nxt = int(torch.searchsorted(csum, torch.tensor(lim), right=True))
        bounds.append(max(nxt, bounds[-1] + 1))

    def candidates(s: int, e: int):
        cnt = count[s:e]
        t = torch.repeat_interleave(torch.arange(s, e), cnt)
        k = torch.arange(int(cnt.sum())) - torch.repeat_interleave(starts[s:e] - starts[s], cnt)
        it = itab.index_select(0, t)
        q = torch.div(k, it[:, 2], rounding_mode="floor")
        col = it[:, 0] + (k - q * it[:, 2])
        row = it[:, 1] + q
        ft = ftab.index_select(0, t)
        dx = col.to(torch.float64) + (0.5 - ft[:, 0])
        dy = row.to(torch.float64) + (0.5 - ft[:, 1])
        l1 = dx * ft[:, 2] + dy * ft[:, 3]
        l2 = dx * ft[:, 4] + dy * ft[:, 5]
        l0 = 1.0 - l1 - l2
        inside = (l0 >= 0) & (l1 >= 0) & (l2 >= 0)
        t, row, col, ft = t[inside], row[inside], col[inside], ft[inside]
        q = torch.stack([l0[inside], l1[inside], l2[inside]], 1) * ft[:, 6:9]
        inv_z = q.sum(1)
        qd = ((1.0 / inv_z - zlo) * zscale).clamp(0, 2**dbits - 2).to(torch.int64)
        key = (qd << fbits) | fid[t]
        return row * w + col, key, q / inv_z[:, None], t

    chunks = list(zip(bounds[:-1], bounds[1:]))
    for pix, _, bc, t in nearest_fragments(zbuf, chunks, candidates):
        pix_to_face[pix] = fid[t]
        bary[pix] = bc
    covered = zbuf != empty
    assert bool((pix_to_face[covered] >= 0).all())
    return pix_to_face.view(h, w), bary.view(h, w, 3), cut


def rasterize_template(
    vertices: np.ndarray | torch.Tensor,
    faces: np.ndarray | torch.Tensor,
    cameras: list[Camera],
    *,
    near: float = 1e-3,
    name: str = "mesh",
    require_coverage: bool = True,
) -> TemplateRaster:
    """Rasterise a fixed mesh from every camera (exact, float64).

    Args:
        vertices: (N, 3) metres, in the cameras' world frame (the normalised body frame).
        faces: (F, 3) triangle indices.
        cameras: the views; all may have different sizes only if they share H and W (stacked output).
        near: triangles with a corner closer than this depth (metres) are left out, with a warning.
        name: what to call the mesh in messages.
        require_coverage: raise if a camera sees no pixel of the mesh (a black image is never right).

    Returns:
        The :class:`TemplateRaster`. Degenerate triangles (repeated corners or zero area) are dropped with a
        :class:`DegenerateTriangleWarning` naming their count.
    """
    v, f = check_mesh(vertices, faces, name)
    if not cameras:
        raise SkinfreeError("rasterize_template needs at least one camera")
    if len({(c.height, c.width) for c in cameras}) != 1:
        raise SkinfreeError("all cameras of a template raster must share one image size")
    degen = degenerate_faces(v, f)
    nd = int(degen.sum())
    if nd == len(f):
        raise SkinfreeError(f"{name}: all {nd} triangles are degenerate (zero area)")
    if nd:
        warnings.warn(
            f"{name}: dropped {nd} degenerate triangles (of {len(f)}) from the raster", DegenerateTriangleWarning,
            stacklevel=2,
        )
    face_ids = torch.nonzero(~degen).squeeze(1)
    p2f, bary = [], []
    for cam in cameras:
        p, b, cut = _rasterize_view(v, f, face_ids, cam, near)
        if cut:
            warnings.warn(
                f"{name}: {cut} triangles cross the near plane of camera {cam.name!r} and were left out",
                stacklevel=2,
            )
        if require_coverage and not bool((p >= 0).any()):
            raise SkinfreeError(f"camera {cam.name!r} sees no pixel of {name} (check the camera framing)")
        p2f.append(p)
        bary.append(b)
    meta = {"fingerprint": mesh_fingerprint(v, f, [c.to_dict() for c in cameras]), "degenerate_dropped": nd}
    return TemplateRaster(
        torch.stack(p2f), torch.stack(bary).to(torch.float32), list(cameras), v.shape[0], f,
        v.to(torch.float32), meta,
    )
