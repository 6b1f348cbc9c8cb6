"""Triangle-mesh helpers every stage shares: edges, vertex normals and the one-ring mean operator.

Each function takes numpy or torch where both occur among its callers and returns the same type.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np
import scipy.sparse as sp
import torch

from skinfree.errors import SkinfreeError


def face_edges(faces: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """(3F, 2) the three edges of every face of ``faces`` (F, 3), each sorted (smaller index first).

    Shared edges appear once per face, so counting them finds the boundary (edges of one face).
    """
    if torch.is_tensor(faces):
        f = faces.long()
        return torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).sort(1).values
    f = np.asarray(faces, np.int64)
    return np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)


def mesh_edges(faces: np.ndarray | torch.Tensor) -> np.ndarray | torch.Tensor:
    """(E, 2) int64 unique undirected edges of ``faces`` (F, 3), rows sorted, lexicographic order.

    Self-edges of degenerate faces (a repeated vertex) are dropped: they have no length to keep.
    """
    e = face_edges(faces)
    e = torch.unique(e, dim=0) if torch.is_tensor(e) else np.unique(e, axis=0)
    return e[e[:, 0] != e[:, 1]]


def vertex_normals(
    vertices: torch.Tensor | np.ndarray,
    faces: torch.Tensor | np.ndarray,
    eps: float = 1e-12,
    default: Sequence[float] | None = None,
):
    """Unit area-weighted vertex normals (differentiable in torch).

    Args:
        vertices: (N, 3) or (B, N, 3) positions (torch or numpy; the result has the same type and dtype).
        faces: (F, 3) int triangles; normals follow their winding (counter-clockwise = outward).
        eps: norm floor, so isolated vertices get a zero normal rather than NaN.
        default: the normal of vertices whose summed face normal is at most ``eps`` long (e.g. on no face);
            ``None`` leaves them at (near) zero.

    Returns:
        Normals shaped like ``vertices``.
    """
    is_np = not torch.is_tensor(vertices)
    v = torch.as_tensor(np.ascontiguousarray(vertices)) if is_np else vertices  # torch refuses negative strides
    f = torch.as_tensor(np.ascontiguousarray(faces) if not torch.is_tensor(faces) else faces, device=v.device).long()
    if v.shape[-1] != 3 or v.ndim not in (2, 3):
        raise SkinfreeError(f"vertices must be (N, 3) or (B, N, 3), got {tuple(v.shape)}")
    squeeze = v.ndim == 2
    if squeeze:
        v = v.unsqueeze(0)
    a, b, c = v[:, f[:, 0]], v[:, f[:, 1]], v[:, f[:, 2]]
    fn = torch.cross(b - a, c - a, dim=-1)  # length = 2 * area: area weighting for free
    n = torch.zeros_like(v)
    for k in range(3):
        n = n.index_add(1, f[:, k], fn)
    norm = n.norm(dim=-1, keepdim=True)
    n = n / norm.clamp_min(eps)
    if default is not None:
        n = torch.where(norm > eps, n, torch.as_tensor(default, dtype=n.dtype, device=n.device))
    if squeeze:
        n = n.squeeze(0)
    return n.numpy() if is_np else n


def neighbour_mean(faces: np.ndarray, n: int) -> sp.csr_matrix:
    """(N, N) sparse row-stochastic operator: each vertex -> the mean of its one-ring neighbours.

    Vertices on no edge map to themselves, so one application is a Laplacian smoothing step with lambda 1.
    """
    e = mesh_edges(faces)
    a = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])), shape=(n, n)).tocsr()
    deg = np.asarray(a.sum(1)).ravel()
    lone = deg == 0
    a = a + sp.csr_matrix((np.ones(lone.sum()), (np.nonzero(lone)[0], np.nonzero(lone)[0])), shape=(n, n))
    return sp.diags(1.0 / np.maximum(deg + lone, 1)) @ a
