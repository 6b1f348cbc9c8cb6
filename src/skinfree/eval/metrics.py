"""Garment-animation metrics: RMSE, Hausdorff distance, STED, body penetration, normal error, wrinkle ratio.

Every function takes predicted and ground-truth vertex sequences (T, N, 3) in metres (numpy or torch, same
topology, vertex ``i`` of one matches vertex ``i`` of the other) and reports distances in millimetres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch
from scipy.spatial import cKDTree

from skinfree.data.realism import wrinkle_angles
from skinfree.errors import SkinfreeError
from skinfree.geometry.mesh import mesh_edges, vertex_normals
from skinfree.geometry.sdf import BodySDF

MM = 1000.0

ArrayLike = np.ndarray | torch.Tensor


def _seq(x: ArrayLike, name: str) -> np.ndarray:
    if isinstance(x, torch.Tensor):
        x = x.detach().cpu().numpy()
    a = np.asarray(x, dtype=np.float64)
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3 or a.shape[-1] != 3 or a.shape[0] == 0 or a.shape[1] == 0:
        raise SkinfreeError(f"{name} must be a (T, N, 3) vertex sequence, got shape {tuple(a.shape)}")
    if not np.isfinite(a).all():
        frames = np.nonzero(~np.isfinite(a).all(axis=(1, 2)))[0].tolist()
        raise SkinfreeError(f"{name} has non-finite vertices in frame(s) {frames}")
    return a


def _pair(pred: ArrayLike, gt: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
    p, g = _seq(pred, "prediction"), _seq(gt, "ground truth")
    if p.shape != g.shape:
        raise SkinfreeError(f"prediction {p.shape} and ground truth {g.shape} differ in shape")
    return p, g


def rmse(pred: ArrayLike, gt: ArrayLike) -> np.ndarray:
    """Per-frame root-mean-square vertex error, (T,) millimetres.

    ``rms_t = sqrt( (1/N) * sum_i |p_ti - g_ti|^2 )``. The clip RMSE over all vertices and frames is
    :func:`rmse_clip` (``sqrt(mean_t rms_t^2)``, not the mean of ``rms_t``).
    """
    p, g = _pair(pred, gt)
    return np.sqrt(((p - g) ** 2).sum(-1).mean(-1)) * MM


def rmse_clip(pred: ArrayLike, gt: ArrayLike) -> float:
    """RMSE over all vertices and frames of a clip, millimetres: ``sqrt( (1/TN) sum_t,i |p_ti - g_ti|^2 )``."""
    p, g = _pair(pred, gt)
    return float(np.sqrt(((p - g) ** 2).sum(-1).mean()) * MM)


def hausdorff(pred: ArrayLike, gt: ArrayLike) -> np.ndarray:
    """Per-frame symmetric Hausdorff distance between the vertex sets, (T,) millimetres.

    ``H_t = max( max_i min_j |p_ti - g_tj|, max_j min_i |g_tj - p_ti| )`` (vertex sets, not surfaces, and
    no correspondence is used). Average over frames for a clip figure. The vertex counts may differ.
    """
    p, g = _seq(pred, "prediction"), _seq(gt, "ground truth")
    if p.shape[0] != g.shape[0]:
        raise SkinfreeError(f"prediction has {p.shape[0]} frames, ground truth {g.shape[0]}")
    out = np.empty(p.shape[0])
    for t in range(p.shape[0]):
        d_pg = cKDTree(g[t]).query(p[t])[0].max()
        d_gp = cKDTree(p[t]).query(g[t])[0].max()
        out[t] = max(d_pg, d_gp)
    return out * MM


def _edges(faces: ArrayLike | None, edges: ArrayLike | None, n: int) -> np.ndarray:
    if (faces is None) == (edges is None):
        raise SkinfreeError("STED needs exactly one of faces or edges")
    if edges is None:
        f = np.asarray(faces.cpu() if isinstance(faces, torch.Tensor) else faces, dtype=np.int64)
        if f.ndim != 2 or f.shape[1] != 3:
            raise SkinfreeError(f"faces must be (F, 3), got {tuple(f.shape)}")
        e = mesh_edges(f)
    else:
        e = np.asarray(edges.cpu() if isinstance(edges, torch.Tensor) else edges, dtype=np.int64)
        if e.ndim != 2 or e.shape[1] != 2:
            raise SkinfreeError(f"edges must be (E, 2), got {tuple(e.shape)}")
    e = np.unique(np.sort(e, axis=1), axis=0)
    e = e[e[:, 0] != e[:, 1]]
    if len(e) == 0 or e.min() < 0 or e.max() >= n:
        raise SkinfreeError("STED: no edges, or edge indices out of range")
    return e


def sted(
    pred: ArrayLike,
    gt: ArrayLike,
    faces: ArrayLike | None = None,
    edges: ArrayLike | None = None,
    width: int = 1,
    dt: float = 1.0,
    c: float = 0.2,
    return_parts: bool = False,
) -> float | dict[str, float]:
    """Spatio-temporal edge difference (Váša & Skala 2010/2011) of a clip; unitless (relative lengths).

    Spatial part. For each edge ``e = (a, b)`` and frame ``t`` the relative edge difference is
    ``ed = (|p_a - p_b| - |g_a - g_b|) / |g_a - g_b|``. Around each vertex ``v`` take the edges touching the
    ``(width - 1)``-ring of ``v`` (``width=1``: the edges incident to ``v``), weight them by their ground-truth
    lengths ``l``, and take the weighted standard deviation
    ``dev(v, t) = sqrt( sum l (ed - avg)^2 / sum l )`` with ``avg = sum l ed / sum l``;
    ``STED_s = mean_{v,t} dev(v, t)``. A rigid motion or a uniform scaling gives 0; only a change of *relative*
    local edge lengths counts.

    Temporal part. Each vertex's motion between frames ``t`` and ``t+1`` is a temporal edge of length
    ``tl = sqrt(|x_{t+1} - x_t|^2 + tau^2)``, ``tau = dt * (mean ground-truth edge length)``, so that still
    vertices do not divide by zero; ``ted = |tl_pred - tl_gt| / tl_gt`` and ``STED_t = mean_{v,t} ted``
    (0 for a single frame).

    Combined: ``STED = sqrt(STED_s^2 + c^2 STED_t^2)``.

    Args:
        pred, gt: (T, N, 3) vertex sequences in metres, same topology.
        faces: (F, 3) triangles, or ``edges``: (E, 2) vertex pairs (exactly one of the two).
        width: spatial neighbourhood size in rings (the original uses a geodesic radius with fractional edges;
            rings are the usual mesh-topology stand-in).
        dt: time step expressed in mean edge lengths (the original's ``dt`` sets the same space-time trade-off).
        c: weight of the temporal part.
        return_parts: return ``{"spatial", "temporal", "sted"}`` instead of the combined value.
    """
    p, g = _pair(pred, gt)
    if width < 1:
        raise SkinfreeError(f"STED width must be >= 1 ring, got {width}")
    if dt <= 0:
        raise SkinfreeError(f"STED dt must be positive, got {dt}")
    e = _edges(faces, edges, p.shape[1])
    lg = np.linalg.norm(g[:, e[:, 0]] - g[:, e[:, 1]], axis=-1)  # (T, E)
    if (lg <= 0).any():
        raise SkinfreeError("STED: ground truth has zero-length edges")
    spatial = _sted_spatial(p, e, lg, width)
    temporal = _sted_temporal(p, g, dt * float(lg.mean())) if p.shape[0] > 1 else 0.0
    total = float(np.sqrt(spatial**2 + c**2 * temporal**2))
    if return_parts:
        return {"spatial": spatial, "temporal": temporal, "sted": total}
    return total


def _sted_spatial(p: np.ndarray, e: np.ndarray, lg: np.ndarray, width: int) -> float:
    """STED's spatial part: the mean over vertices and frames of the length-weighted deviation of the relative
    edge differences around each vertex (see :func:`sted`); ``lg`` (T, E) the ground truth's edge lengths."""
    T, N = p.shape[:2]
    E = len(e)
    lp = np.linalg.norm(p[:, e[:, 0]] - p[:, e[:, 1]], axis=-1)
    ed = (lp - lg) / lg
    # incidence (N, E): vertex v "sees" edge e if e touches the (width-1)-ring of v
    rows = np.concatenate([e[:, 0], e[:, 1]])
    cols = np.concatenate([np.arange(E), np.arange(E)])
    inc = sp.csr_matrix((np.ones(2 * E), (rows, cols)), shape=(N, E))
    adj = sp.csr_matrix((np.ones(2 * E), (rows, np.concatenate([e[:, 1], e[:, 0]]))), shape=(N, N))
    reach = sp.identity(N, format="csr")
    for _ in range(width - 1):
        reach = ((reach + reach @ adj) > 0).astype(np.float64)
    nb = ((reach @ inc) > 0).astype(np.float64).tocsr()  # (N, E): edges in each vertex's neighbourhood
    w = lg.T  # (E, T)
    s0 = nb @ w
    s1 = nb @ (w * ed.T)
    has = s0[:, 0] > 0  # isolated vertices have no edges
    avg = np.where(has[:, None], s1 / np.where(has[:, None], s0, 1.0), 0.0)
    # centred second moment (not E[x^2] - avg^2, which cancels badly when the deviation is tiny)
    coo = nb.tocoo()
    vals = w[coo.col] * (ed.T[coo.col] - avg[coo.row]) ** 2  # (nnz, T)
    flat = (coo.row[:, None] * T + np.arange(T)[None]).ravel()
    m2 = np.bincount(flat, weights=vals.ravel(), minlength=N * T).reshape(N, T)[has]
    return float(np.sqrt(m2 / s0[has]).mean())


def _sted_temporal(p: np.ndarray, g: np.ndarray, tau: float) -> float:
    """STED's temporal part: the mean relative difference of the vertices' space-time steps (see :func:`sted`)."""
    tg = np.sqrt(((g[1:] - g[:-1]) ** 2).sum(-1) + tau**2)
    tp = np.sqrt(((p[1:] - p[:-1]) ** 2).sum(-1) + tau**2)
    return float((np.abs(tp - tg) / tg).mean())


@dataclass
class Penetration:
    """Garment-in-body figures per frame.

    Attributes:
        fraction: (T,) fraction of garment vertices strictly inside the body (winding-number test).
        mean_depth_mm: (T,) mean depth of the inside vertices below the body surface (0 where none).
        max_depth_mm: (T,) largest such depth (0 where none).
    """

    fraction: np.ndarray
    mean_depth_mm: np.ndarray
    max_depth_mm: np.ndarray


def penetration(
    garment: ArrayLike,
    body_vertices: ArrayLike,
    body_faces: ArrayLike,
) -> Penetration:
    """How much of the garment lies inside the body, per frame.

    A garment vertex ``x`` is inside when the body's generalised winding number at ``x`` exceeds 1/2 (robust
    where a posed body intersects itself); its depth is its distance to the closest body surface point, so
    ``fraction_t = |{i : inside}| / N`` and ``depth_ti = -SDF(x_ti)`` for inside vertices.

    Args:
        garment: (T, N, 3) garment vertices, metres.
        body_vertices: (T, V, 3) posed body vertices, metres, same frames.
        body_faces: (F, 3) body triangles.
    """
    gv = _seq(garment, "garment")
    bv = _seq(body_vertices, "body")
    if gv.shape[0] != bv.shape[0]:
        raise SkinfreeError(f"garment has {gv.shape[0]} frames, body {bv.shape[0]}")
    sdf = BodySDF(bv, body_faces, sign_mode="winding")
    d = sdf.query(gv.astype(np.float32))[0].numpy().astype(np.float64)
    inside = d < 0
    depth = np.where(inside, -d, 0.0)
    count = inside.sum(axis=1)
    mean_depth = np.where(count > 0, depth.sum(axis=1) / np.maximum(count, 1), 0.0)
    return Penetration(
        fraction=count / gv.shape[1],
        mean_depth_mm=mean_depth * MM,
        max_depth_mm=depth.max(axis=1) * MM,
    )


def normal_error(pred: ArrayLike, gt: ArrayLike, faces: ArrayLike) -> np.ndarray:
    """(T,) mean angle in degrees between the predicted and the ground-truth vertex normals, per frame.

    Args:
        pred, gt: (T, N, 3) vertices, metres, same topology; faces: (F, 3).
    """
    p, g = _pair(pred, gt)
    f = np.asarray(faces, np.int64)
    a, b = vertex_normals(p, f), vertex_normals(g, f)
    ok = (np.linalg.norm(a, axis=-1) > 0) & (np.linalg.norm(b, axis=-1) > 0)
    ang = np.degrees(np.arccos(np.clip((a * b).sum(-1), -1.0, 1.0)))
    return np.array([float(ang[t][ok[t]].mean()) if ok[t].any() else float("nan") for t in range(len(ang))])


def wrinkle_ratio(pred: ArrayLike, gt: ArrayLike, faces: ArrayLike) -> float:
    """The prediction's mean wrinkle angle over the ground truth's (1: as wrinkled; below 1: smoother).

    The wrinkle angle is the angle between a mesh's vertex normals and those of its Laplacian-smoothed self
    (:func:`skinfree.data.realism.wrinkle_angles`, as ``skinfree data info`` measures it).
    """
    p, g = _pair(pred, gt)
    f = np.asarray(faces, np.int64)
    return float(np.nanmean(wrinkle_angles(p, f)) / max(float(np.nanmean(wrinkle_angles(g, f))), 1e-12))
