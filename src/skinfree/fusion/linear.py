"""Fast fusion (``fusion.mode: fast``): the fusion of :mod:`skinfree.fusion.fuse` as sparse linear solves.

Every covered pixel is a known barycentric mix of three template vertices, ``P(q) = sum_k b_qk x_k`` (the
renderer is a fixed linear map ``A``, (P, N)). The vertices solve, per frame,

1. positions: ``min_D |A D - (p - pbar)|^2 + alpha d |G D|^2 + eps d |D|^2`` for the displacement
   ``D = x - xbar`` from the template, with ``G`` the edge-difference operator (``|G D|^2`` is the membrane
   energy of the displacement; ``"bilaplacian"`` uses ``|L D|^2``, smoother across hidden regions) and ``d``
   the median diagonal of ``A^T A``. Visible vertices follow the pixels; hidden ones are the smooth
   continuation of the visible displacement; ``alpha`` is the one noise-versus-detail lever. The matrix
   depends only on the template's raster, so it is factorised once per garment and every frame is a
   back-substitution (all frames and coordinates in one call).
2. normals (``normal_weight > 0``): target vertex normals are read from the normal images the same way
   (and normalised); every edge whose two ends are seen should be perpendicular to its mean target normal,
   ``beta d sum_ij (n_ij . (x_i - x_j))^2`` (the linear normal constraint of Nehab et al. 2005), added to
   the position energy. This couples the coordinates, so it is one sparse solve of size 3N per frame.
3. collisions by projection: vertices closer to the posed body than ``contact_eps`` (or inside it) move
   along the SDF gradient to that distance, and the push fades out over their neighbours.

No step size, no iteration count: on exact images it returns the least-squares inverse of the renderer
(test: ``test_fast_fusion_*``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch

from skinfree.errors import SkinfreeError
from skinfree.geometry.mesh import vertex_normals
from skinfree.render.raster import TemplateRaster


def edge_operator(num_vertices: int, edges: np.ndarray) -> sp.csr_matrix:
    """(E, N) signed incidence matrix ``G``: ``(G x)_e = x_i - x_j`` for edge ``e = (i, j)``."""
    e = np.asarray(edges, np.int64)
    rows = np.repeat(np.arange(len(e)), 2)
    vals = np.tile([1.0, -1.0], len(e))
    return sp.csr_matrix((vals, (rows, e.reshape(-1))), shape=(len(e), num_vertices))


def pixel_operator(raster: TemplateRaster) -> tuple[sp.csr_matrix, torch.Tensor]:
    """The renderer as a matrix: ``A`` (P, N) barycentric weights of the covered pixels and their flat
    indices ``pix`` (P,) into ``V * H * W`` (the order of :attr:`AttributeRenderer.pix`)."""
    flat = raster.pix_to_face.reshape(-1)
    pix = torch.nonzero(flat >= 0).squeeze(1)
    vid = raster.faces[flat[pix]].numpy()
    w = raster.bary.reshape(-1, 3)[pix].numpy().astype(np.float64)
    rows = np.broadcast_to(np.arange(len(pix))[:, None], vid.shape)
    a = sp.csr_matrix((w.reshape(-1), (rows.reshape(-1), vid.reshape(-1))), shape=(len(pix), raster.num_vertices))
    return a, pix


class LinearFusion:
    """Prefactored fast fusion for one template (see the module docstring).

    Args:
        template_vertices: (N, 3) template, normalised body frame, metres.
        faces: (F, 3) triangles.
        edges: (E, 2) unique undirected edges.
        raster: the template's raster.
        smooth: ``alpha``, the smoothness weight relative to the pixel data.
        smooth_order: ``"membrane"`` (``|G D|^2``) or ``"bilaplacian"`` (``|L D|^2``).
        normal_weight: ``beta`` (0: positions only).
        min_normal_support: an edge's normal constraint is used only if both ends have at least this much
            pixel support (sum of their barycentric weights) in the normal images.
    """

    def __init__(
        self,
        template_vertices: torch.Tensor,
        faces: torch.Tensor,
        edges: torch.Tensor,
        raster: TemplateRaster,
        smooth: float = 0.01,
        smooth_order: str = "membrane",
        normal_weight: float = 0.0,
        min_normal_support: float = 0.5,
    ) -> None:
        if smooth_order not in ("membrane", "bilaplacian"):
            raise SkinfreeError(f"fusion.smooth_order must be membrane or bilaplacian, got {smooth_order!r}")
        self.template = template_vertices.detach().double().numpy()
        self.faces = faces.numpy()
        self.edges = edges.numpy()
        n = len(self.template)
        self.n = n
        self.a, self.pix = pixel_operator(raster)
        self.at = self.a.T.tocsr()
        ata = (self.at @ self.a).tocsr()
        self.support = np.asarray(self.a.sum(0)).ravel()  # (N,) pixel weight on each vertex
        self.d = float(np.median(ata.diagonal()[ata.diagonal() > 0])) if ata.nnz else 1.0
        g = edge_operator(n, self.edges)
        reg = (g.T @ g) if smooth_order == "membrane" else (lambda lap: lap.T @ lap)(g.T @ g)
        self.reg = (smooth * self.d * reg).tocsr()
        # a small pull to the template keeps pieces no pixel sees well-posed
        self.m = (ata + self.reg + sp.identity(n) * (1e-6 * self.d)).tocsc()
        self._lu = spla.splu(self.m)
        self.pbar = self.a @ self.template  # (P, 3) template image
        self.normal_weight = float(normal_weight)
        self.min_normal_support = float(min_normal_support)
        ends_seen = self.support[self.edges] >= self.min_normal_support
        self.normal_edges = self.edges[ends_seen.all(1)]
        adj = abs(g.T @ g - sp.diags((g.T @ g).diagonal()))
        deg = np.maximum(np.asarray(adj.sum(1)).ravel(), 1.0)
        self._adj = (sp.diags(1.0 / deg) @ adj).tocsr()  # row-normalised neighbour average

    # -- reading ---------------------------------------------------------------------------------
    def _pixels(self, images: torch.Tensor) -> np.ndarray:
        b = images.shape[0]
        return images.permute(0, 1, 3, 4, 2).reshape(b, -1, 3)[:, self.pix].double().numpy()  # (B, P, 3)

    def read(self, images: torch.Tensor, base: np.ndarray, base_pixels: np.ndarray) -> np.ndarray:
        """Smoothed least-squares inverse of the renderer: (B, N, 3) per-vertex attribute ``base + D`` whose
        rendering best matches ``images`` (B, V, 3, H, W), with ``D`` smooth; ``base`` (N, 3) and
        ``base_pixels`` (P, 3) its rendering."""
        p = self._pixels(images) - base_pixels[None]
        b = p.shape[0]
        rhs = np.stack([self.at @ p[i] for i in range(b)], 1).reshape(self.n, -1)  # (N, B*3)
        dx = self._lu.solve(rhs).reshape(self.n, b, 3).transpose(1, 0, 2)
        return base[None] + dx

    # -- the stages ------------------------------------------------------------------------------
    def positions(self, pos_images: torch.Tensor) -> np.ndarray:
        """(B, N, 3) float64 vertices from decoded position images (B, V, 3, H, W), metres."""
        return self.read(pos_images, self.template, self.pbar)

    def with_normals(self, x0: np.ndarray, pos_images: torch.Tensor, nrm_images: torch.Tensor) -> np.ndarray:
        """(B, N, 3) vertices refined by the linear normal constraints, starting from ``x0`` (B, N, 3)."""
        if self.normal_weight <= 0 or len(self.normal_edges) == 0:
            return x0

        nbar = vertex_normals(torch.from_numpy(self.template)[None], torch.from_numpy(self.faces))[0].numpy()
        n = self.read(nrm_images, nbar, self.a @ nbar)
        n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
        p = self._pixels(pos_images)
        e = self.normal_edges
        out = np.empty_like(x0)
        n3 = 3 * self.n
        base = sp.kron(self.m, sp.identity(3), format="csr")  # coordinates interleaved: 3 * v + c
        w = self.normal_weight * self.d
        ge = len(e)
        for b in range(x0.shape[0]):
            ne = n[b, e[:, 0]] + n[b, e[:, 1]]
            ne /= np.maximum(np.linalg.norm(ne, axis=-1, keepdims=True), 1e-12)  # (E, 3)
            # row e: n_e . (x_i - x_j) over the interleaved coordinates
            rows = np.repeat(np.arange(ge), 6)
            cols = np.concatenate([3 * e[:, :1] + np.arange(3), 3 * e[:, 1:] + np.arange(3)], 1).reshape(-1)
            vals = np.concatenate([ne, -ne], 1).reshape(-1)
            c = sp.csr_matrix((vals, (rows, cols)), shape=(ge, n3))
            rhs = (self.at @ p[b] + (self.reg + sp.identity(self.n) * (1e-6 * self.d)) @ self.template).reshape(-1)
            sol = spla.spsolve((base + w * (c.T @ c)).tocsc(), rhs)
            out[b] = sol.reshape(self.n, 3)
        return out

    def project_out(self, x: np.ndarray, sdf, contact_eps: float, spread: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Move vertices closer than ``contact_eps`` to the body (or inside it) out along the SDF gradient to
        that distance; the push fades out over ``spread`` rings of neighbours (halving per ring) so no step
        appears in the surface. Returns the vertices (B, N, 3) and the (B, N) bool of the pushed ones."""
        d, _, grad = sdf.query(torch.from_numpy(x.astype(np.float32)))
        d, grad = d.double().numpy(), grad.double().numpy()
        hit = d < contact_eps
        if not hit.any():
            return x, hit
        push = np.where(hit[..., None], (contact_eps - d)[..., None] * grad, 0.0)  # (B, N, 3)
        total = push.copy()
        front = push
        for _ in range(spread):
            front = 0.5 * np.stack([self._adj @ f for f in front])
            front[hit] = 0.0
            larger = np.linalg.norm(front, axis=-1) > np.linalg.norm(total, axis=-1)
            total = np.where(larger[..., None], front, total)
        return x + total, hit
