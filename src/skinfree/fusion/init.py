"""Vertex position initialisation from position images (paper §3.3, "Vertex Position Initialization").

Visible vertices (a covered pixel weights them) read their position in the view that sees them best: the
renderer's bilinear sample at their own projection where it has one (the paper's "interpolate their pixel
values"), else their representative pixel (largest barycentric weight on them). A vertex no view sees takes the displacement interpolated from the closest visible vertex of each view
(front and back), along the template surface, with weights inversely proportional to the geodesic
distances: ``x_v = vbar_v + (d_b D_f + d_f D_b) / (d_f + d_b)`` for two views, ``D = x - vbar``.
Interpolating displacements rather than positions keeps the template's curvature across the side seam.

Such a reading is off wherever the surface between pixel centres is not flat (~2 mm RMS on a simulated
t-shirt at 256^2). ``readout="lsq"`` (default) instead inverts the renderer: every covered pixel is a known
barycentric mix of three vertices, ``P(q) = sum_k b_qk x_k``, so the visible vertices solve the sparse
least-squares problem ``min_x sum_q |sum_k b_qk x_k - P(q)|^2 + mu d sum_v |x_v - r_v|^2`` with ``r_v`` the
reading above, ``d`` the median diagonal of the normal matrix and ``mu`` small (1e-3). It is exact (up to the
damping) on images rendered from a mesh and falls back to the reading where a vertex has little pixel
support; the damping is uniform, since damping relative to each vertex's own support lets the residual of
well-supported neighbours pile onto weakly supported vertices. The normal matrix depends only on the raster,
so it is factorised once per template, as is the rest of the plan (which vertex reads where).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
import torch
from scipy.sparse.csgraph import dijkstra
from scipy.spatial import cKDTree

from skinfree.errors import SkinfreeError
from skinfree.render.raster import TemplateRaster
from skinfree.render.renderer import AttributeRenderer


@dataclass
class InitPlan:
    """How each vertex is initialised.

    Attributes:
        visible: (N,) bool, read from a pixel.
        view: (N,) int64 view each visible vertex is read from (-1 for the others).
        pixel: (N,) int64 flat pixel index ``i * W + j`` in that view (-1 for the others).
        weight: (N,) float32 reading quality in (0, 1] (1: the pixel value is exactly the vertex's).
        sources: (N, V) int64 closest visible vertex in each view for the non-visible ones (-1: none).
        source_weights: (N, V) float32 interpolation weights (rows sum to 1 for non-visible vertices).
        lsq: the least-squares readout (None: single-pixel readout).
    """

    visible: torch.Tensor
    view: torch.Tensor
    pixel: torch.Tensor
    weight: torch.Tensor
    sources: torch.Tensor
    source_weights: torch.Tensor
    lsq: "LsqReadout | None" = None

    @property
    def num_visible(self) -> int:
        return int(self.visible.sum())


class LsqReadout:
    """The factorised least-squares inverse of the renderer for the visible vertices (see module docstring).

    Args:
        raster: the template raster.
        unknowns: (M,) int64 vertices solved for (the visible ones).
        mu: damping relative to each vertex's pixel support.
    """

    def __init__(self, raster: TemplateRaster, unknowns: np.ndarray, mu: float) -> None:
        flat = raster.pix_to_face.reshape(-1)
        pix = torch.nonzero(flat >= 0).squeeze(1)
        vid = raster.faces[flat[pix]].numpy()  # (P, 3)
        w = raster.bary.reshape(-1, 3)[pix].numpy().astype(np.float64)
        n = raster.num_vertices
        col = np.full(n, -1, np.int64)
        col[unknowns] = np.arange(len(unknowns))
        keep = w > 0
        rows = np.broadcast_to(np.arange(len(pix))[:, None], vid.shape)[keep]
        cols = col[vid[keep]]
        if (cols < 0).any():
            raise SkinfreeError("internal: a pixel weights a vertex that is not solved for")
        a = sp.csr_matrix((w[keep], (rows, cols)), shape=(len(pix), len(unknowns)))
        ata = (a.T @ a).tocsc()
        self.mu = float(mu)
        self.a = a
        self.pix = pix
        self.unknowns = torch.from_numpy(unknowns)
        # uniform damping (see the module docstring)
        self.diag = np.full(len(unknowns), float(np.median(ata.diagonal())))
        self._lu = spla.splu((ata + sp.diags(self.mu * self.diag)).tocsc())

    def solve(self, pos_images: torch.Tensor, reading: torch.Tensor) -> torch.Tensor:
        """(B, M, 3) visible vertices from images (B, V, 3, H, W) and their single-pixel ``reading`` (B, M, 3)."""
        b = pos_images.shape[0]
        p = pos_images.permute(0, 1, 3, 4, 2).reshape(b, -1, 3)[:, self.pix].double().numpy()  # (B, P, 3)
        rhs = np.stack([self.a.T @ p[i] for i in range(b)])  # (B, M, 3)
        rhs += self.mu * self.diag[None, :, None] * reading.double().numpy()
        m = rhs.shape[1]
        x = self._lu.solve(rhs.transpose(1, 0, 2).reshape(m, -1))
        return torch.from_numpy(x.reshape(m, b, 3).transpose(1, 0, 2).copy()).to(pos_images.dtype)


def make_init_plan(
    template_vertices: torch.Tensor,
    edges: torch.Tensor,
    raster: TemplateRaster,
    min_weight: float = 0.0,
    readout: str = "lsq",
    lsq_mu: float = 1e-3,
) -> InitPlan:
    """Plan the initialisation for one template.

    Args:
        template_vertices: (N, 3) metres.
        edges: (E, 2) unique undirected edges.
        raster: the template's raster (its vertex-pixel lookup decides visibility).
        min_weight: a vertex counts as visible in a view only if its best pixel gives it more than this
            barycentric weight (0: any covered pixel touching it).
        readout: ``"lsq"`` (invert the renderer, see the module docstring) or ``"pixel"`` (the paper's
            reading at one pixel).
        lsq_mu: damping of the least-squares readout.
    """
    if readout not in ("lsq", "pixel"):
        raise SkinfreeError(f"unknown position readout {readout!r} (known: lsq, pixel)")
    vt = template_vertices.detach().cpu().double().numpy()
    n = vt.shape[0]
    pix, w = raster.vertex_pixel_lookup()  # (V, N)
    vis_view = (w > min_weight) & (pix >= 0)
    best_w, best_view = torch.where(vis_view, w, torch.zeros_like(w)).max(0)
    visible = best_w > 0
    view = torch.where(visible, best_view, torch.full_like(best_view, -1))
    pixel = torch.where(visible, pix.gather(0, best_view[None]).squeeze(0), torch.full_like(best_view, -1))
    if not bool(visible.any()):
        raise SkinfreeError("no template vertex is visible in any view: cannot initialise from position images")

    sources, sw = _hidden_sources(vt, edges.cpu().numpy(), vis_view.numpy(), visible.numpy())
    lsq = None
    if readout == "lsq":
        # solve for every vertex some pixel weights (visible or not by min_weight); read only the visible ones
        touched = np.zeros(n, bool)
        flat = raster.pix_to_face.reshape(-1)
        pf = flat[flat >= 0]
        bw = raster.bary.reshape(-1, 3)[flat >= 0]
        touched[raster.faces[pf][bw > 0].numpy()] = True
        lsq = LsqReadout(raster, np.nonzero(touched)[0], lsq_mu)
    return InitPlan(
        lsq=lsq,
        visible=visible,
        view=view,
        pixel=pixel,
        weight=best_w.to(torch.float32),
        sources=torch.from_numpy(sources),
        source_weights=torch.from_numpy(sw.astype(np.float32)),
    )


def _hidden_sources(vt: np.ndarray, e: np.ndarray, vis_view: np.ndarray, visible: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Where each hidden vertex takes its displacement from: per view, its nearest vertex visible in that view
    along the mesh (``sources`` (N, V) int64, -1 where none) and inverse-distance weights ``sw`` (N, V) over
    them, summing to 1 per hidden vertex (0 on visible vertices), for template vertices ``vt`` (N, 3) metres,
    edges ``e`` (E, 2), visibility per view ``vis_view`` (V, N) and in any view ``visible`` (N,)."""
    n, nv = len(vt), len(vis_view)
    length = np.linalg.norm(vt[e[:, 0]] - vt[e[:, 1]], axis=1)
    length = np.maximum(length, 1e-9)  # csgraph drops zero-weight edges
    graph = sp.coo_matrix((length, (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
    sources = np.full((n, nv), -1, np.int64)
    dists = np.full((n, nv), np.inf)
    hidden = ~visible
    for s in range(nv):
        idx = np.nonzero(vis_view[s])[0]
        if len(idx) == 0:
            continue
        d, _, src = dijkstra(graph, directed=False, indices=idx, min_only=True, return_predecessors=True)
        ok = np.isfinite(d) & (src >= 0)
        sources[ok, s] = src[ok]
        dists[ok, s] = d[ok]
    # a hidden vertex with no path to any visible vertex (a separate piece): nearest visible in space
    orphan = hidden & ~np.isfinite(dists).any(1)
    if orphan.any():
        vis_idx = np.nonzero(visible)[0]
        d, k = cKDTree(vt[vis_idx]).query(vt[orphan])
        sources[orphan] = -1
        dists[orphan] = np.inf
        sources[orphan, 0] = vis_idx[k]
        dists[orphan, 0] = d
    inv = np.where(np.isfinite(dists), 1.0 / np.maximum(dists, 1e-9), 0.0)
    sw = inv / np.maximum(inv.sum(1, keepdims=True), 1e-30)
    sw[~hidden] = 0
    sources[~hidden] = -1
    return sources, sw


def initial_positions(
    plan: InitPlan,
    template_vertices: torch.Tensor,
    pos_images: torch.Tensor,
    renderer: AttributeRenderer | None = None,
) -> torch.Tensor:
    """(B, N, 3) initial vertices from decoded position images (B, V, 3, H, W) in metres.

    The single-pixel reading of a visible vertex is the renderer's bilinear sample at its projection
    (:meth:`AttributeRenderer.sample`, the paper's "interpolate the pixel values") where that sample exists,
    else its representative pixel; the least-squares readout (if planned) then refines the visible vertices.
    """
    b, v, c, h, w = pos_images.shape
    vis = plan.visible
    flat = pos_images.reshape(b, v, c, h * w)
    out = template_vertices.to(pos_images.dtype)[None].repeat(b, 1, 1)
    vid = torch.nonzero(vis).squeeze(1)
    out[:, vid] = flat.transpose(2, 3)[:, plan.view[vid], plan.pixel[vid]]  # (B, n_vis, 3)
    if renderer is not None:
        smp = renderer.sample(pos_images)
        use = vis & (smp.weight > 0)
        out[:, use] = smp.values[:, use]
    if plan.lsq is not None:
        u = plan.lsq.unknowns
        out[:, u] = plan.lsq.solve(pos_images, out[:, u])
        out[:, ~vis] = template_vertices.to(out.dtype)[~vis]
    disp = out - template_vertices.to(out.dtype)[None]
    hid = torch.nonzero(~vis).squeeze(1)
    if len(hid):
        src = plan.sources[hid]  # (H, V)
        sw = plan.source_weights[hid].to(out.dtype)
        d = disp[:, src.clamp_min(0)] * (sw * (src >= 0).to(out.dtype))[None, :, :, None]  # (B, H, V, 3)
        out[:, hid] = template_vertices.to(out.dtype)[hid][None] + d.sum(2)
    return out


def check_plan_matches(renderer: AttributeRenderer, plan: InitPlan) -> None:
    """Raise if the plan was made for another topology than the renderer's."""
    if plan.visible.shape[0] != renderer.num_vertices:
        raise SkinfreeError(
            f"initialisation plan is for {plan.visible.shape[0]} vertices, renderer for {renderer.num_vertices}"
        )
