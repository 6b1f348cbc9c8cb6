"""Geometry helpers for fitting garments to the rest-pose body: selection, offset, smoothing, push-out."""

from __future__ import annotations

import numpy as np
import torch
import trimesh
from scipy.spatial import cKDTree

from skinfree.body.base import BodyModel, BodyOutput
from skinfree.garments.template import GarmentTemplate
from skinfree.geometry.mesh import face_edges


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
    uniq, counts = np.unique(face_edges(faces), axis=0, return_counts=True)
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


def refit_template(tpl: GarmentTemplate, body, shape: np.ndarray) -> GarmentTemplate:
    """Carry a template fitted to one body shape onto another by the displacement of its nearest body vertex,
    then push it out of the new body. Topology (and so the rendered silhouette's triangles) is unchanged.

    Args:
        tpl: the template, fitted to ``tpl.body_shape``.
        body: the body model (its ``rest_vertices(shape)`` and ``faces``).
        shape: the new body shape parameters.

    Returns:
        A new template at ``shape``: vertices moved, pins re-attached to the nearest new body vertices.
    """
    src = body.rest_vertices(tpl.body_shape).numpy().astype(np.float64)
    dst = body.rest_vertices(shape).numpy().astype(np.float64)
    nn = cKDTree(src).query(tpl.vertices, k=4)
    w = 1.0 / np.maximum(nn[0], 1e-6)
    w /= w.sum(1, keepdims=True)
    disp = (w[..., None] * (dst - src)[nn[1]]).sum(1)
    v = push_out(tpl.vertices + disp, body_trimesh(dst, body.faces.numpy()), 0.009)
    pin_body = cKDTree(dst).query(v[tpl.pins])[1] if len(tpl.pins) else tpl.pin_body_vertices
    sewn = None if tpl.rest_shape is None else tpl.rest_shape + (v - tpl.vertices)
    return GarmentTemplate(tpl.name, tpl.garment_type, v, tpl.faces, tpl.pins, pin_body, tpl.loose, shape,
                           rest_shape=sewn, fabric=tpl.fabric)


class CanonicalBody:
    """The body at the canonical (zero) pose, per body shape, with garment templates carried onto each shape."""

    def __init__(self, body: BodyModel, template: GarmentTemplate) -> None:
        self.body = body
        self.template = template
        self._rest: dict[bytes, BodyOutput] = {}
        self._tpl: dict[bytes, np.ndarray] = {}

    def rest(self, shape: np.ndarray) -> BodyOutput:
        """The body at zero pose for ``shape``: vertices (1, V, 3), bone transforms (1, J, 4, 4)..."""
        key = np.asarray(shape, np.float32).tobytes()
        if key not in self._rest:
            self._rest[key] = self.body.forward(torch.zeros(1, len(self.body.bone_names), 3), None, shape)
        return self._rest[key]

    def template_vertices(self, shape: np.ndarray) -> np.ndarray:
        """(N, 3) the template on ``shape`` at zero pose (refitted like the generator does for other shapes)."""
        shape = np.asarray(shape, np.float32)
        key = shape.tobytes()
        if key not in self._tpl:
            ts = self.template.body_shape
            if ts is None or np.allclose(ts, shape, atol=1e-6):
                self._tpl[key] = self.template.vertices
            else:
                self._tpl[key] = refit_template(self.template, self.body, shape).vertices
        return self._tpl[key]
