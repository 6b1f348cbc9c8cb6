"""Geometry helpers for fitting garments to the rest-pose body: selection, offset, smoothing, push-out."""

from __future__ import annotations

import numpy as np
import trimesh
from scipy.spatial import cKDTree


def body_trimesh(vertices: np.ndarray, faces: np.ndarray) -> trimesh.Trimesh:
    return trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)


def submesh_from_vertex_mask(vertices: np.ndarray, faces: np.ndarray, keep: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The largest connected piece of the faces whose three corners are all kept.

    Returns (vertices (n,3), faces (f,3), source vertex index (n,)).
    """
    fmask = keep[faces].all(axis=1)
    sub = trimesh.Trimesh(vertices, faces[fmask], process=False)
    parts = sub.split(only_watertight=False)
    if len(parts) == 0:
        raise ValueError("garment selection is empty")
    # split() re-indexes; map back through nearest original vertex
    big = max(parts, key=lambda m: len(m.faces))
    src = cKDTree(vertices).query(big.vertices)[1]
    return np.asarray(big.vertices), np.asarray(big.faces), src


def smooth(vertices: np.ndarray, faces: np.ndarray, iterations: int = 10) -> np.ndarray:
    """Taubin smoothing (does not shrink), boundary included."""
    m = trimesh.Trimesh(vertices.copy(), faces, process=False)
    trimesh.smoothing.filter_taubin(m, lamb=0.5, nu=-0.53, iterations=iterations)
    return np.asarray(m.vertices)


def push_out(
    vertices: np.ndarray,
    body: trimesh.Trimesh,
    min_clearance: float,
    iterations: int = 3,
) -> np.ndarray:
    """Move every vertex that is inside the body or closer than ``min_clearance`` (m) outward along the
    body's surface normal at the closest point until it is ``min_clearance`` outside."""
    v = np.asarray(vertices, np.float64).copy()
    for _ in range(iterations):
        closest, dist, tri = trimesh.proximity.closest_point(body, v)
        inside = body.contains(v)
        signed = np.where(inside, -dist, dist)
        bad = signed < min_clearance
        if not bad.any():
            break
        n = body.face_normals[tri[bad]]
        v[bad] = closest[bad] + n * min_clearance * 1.05
    return v


def signed_distance(points: np.ndarray, body: trimesh.Trimesh) -> np.ndarray:
    """(n,) signed distance in metres to a watertight body (negative inside)."""
    closest, dist, _ = trimesh.proximity.closest_point(body, points)
    return np.where(body.contains(points), -dist, dist)


def boundary_loops(faces: np.ndarray) -> list[np.ndarray]:
    """Vertex index arrays of each boundary loop of a triangle mesh."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    es = np.sort(e, axis=1)
    uniq, counts = np.unique(es, axis=0, return_counts=True)
    bnd = uniq[counts == 1]
    adj: dict[int, list[int]] = {}
    for a, b in bnd:
        adj.setdefault(int(a), []).append(int(b))
        adj.setdefault(int(b), []).append(int(a))
    seen: set[int] = set()
    loops = []
    for start in adj:
        if start in seen:
            continue
        loop = [start]
        seen.add(start)
        prev, cur = None, start
        while True:
            nxt = [n for n in adj[cur] if n != prev and n not in seen]
            if not nxt:
                break
            prev, cur = cur, nxt[0]
            loop.append(cur)
            seen.add(cur)
        loops.append(np.array(loop, dtype=np.int64))
    return loops


def ring_grid_faces(n_around: int, n_rings: int) -> np.ndarray:
    """Triangles of a closed-around tube with ``n_rings`` rings of ``n_around`` vertices (ring-major)."""
    faces = []
    for r in range(n_rings - 1):
        for k in range(n_around):
            a = r * n_around + k
            b = r * n_around + (k + 1) % n_around
            c = a + n_around
            d = b + n_around
            faces.append((a, c, b))
            faces.append((b, c, d))
    return np.array(faces, dtype=np.int64)


def remesh(vertices: np.ndarray, faces: np.ndarray, edge: float, iterations: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Isotropic remeshing to ``edge`` (m) mean edge length with MeshLab (pymeshlab), boundaries kept.

    Uniform triangles let the cloth solver converge at one rate everywhere (tiny edges near the collar of a
    body-derived mesh otherwise stretch first) and give a resolution set by the garment, not the body mesh.
    Returns (vertices (n, 3) float64, faces (f, 3) int64).
    """
    import pymeshlab

    ms = pymeshlab.MeshSet()
    ms.add_mesh(pymeshlab.Mesh(np.asarray(vertices, np.float64), np.asarray(faces, np.int32)))
    ms.meshing_isotropic_explicit_remeshing(
        iterations=iterations, targetlen=pymeshlab.PureValue(float(edge)), featuredeg=60.0,
        maxsurfdist=pymeshlab.PureValue(float(edge) * 0.25),
    )
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), np.float64), np.asarray(m.face_matrix(), np.int64)
