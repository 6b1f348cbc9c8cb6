"""The shared mesh helpers: one edges-from-faces, one vertex-normal routine with each caller's defaults."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skinfree.errors import SkinfreeError
from skinfree.geometry.mesh import face_edges, mesh_edges, neighbour_mean, vertex_normals
from skinfree.viz.zbuffer import vertex_normals as drawing_normals

# two triangles of the z = 0 plane sharing edge (1, 2), counter-clockwise seen from +z; vertex 4 on no face
V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [5, 5, 5]], np.float64)
F = np.array([[0, 1, 2], [1, 3, 2]])


def test_edges_are_unique_sorted_and_skip_degenerate_faces():
    e = mesh_edges(F)
    assert e.tolist() == [[0, 1], [0, 2], [1, 2], [1, 3], [2, 3]] and e.dtype == np.int64
    assert torch.equal(mesh_edges(torch.as_tensor(F)), torch.as_tensor(e))
    assert mesh_edges(np.array([[0, 0, 1]])).tolist() == [[0, 1]]  # the self-edge of a degenerate face is gone
    counts = np.unique(face_edges(F), axis=0, return_counts=True)[1]
    assert sorted(counts.tolist()) == [1, 1, 1, 1, 2]  # the shared edge twice: boundary = count 1


def test_vertex_normals_keep_type_shape_and_each_callers_default():
    n = vertex_normals(V, F)
    assert isinstance(n, np.ndarray) and n.dtype == np.float64 and n.shape == V.shape
    assert np.allclose(n[:4], [0, 0, 1]) and np.all(n[4] == 0)  # no face: zero, not NaN
    batched = vertex_normals(np.stack([V, -V]), F)
    assert batched.shape == (2, 5, 3) and np.allclose(batched[1, :4], [0, 0, 1])  # mirrored: still +z winding
    d = drawing_normals(V, F)  # the drawings want float32 and a usable normal everywhere
    assert d.dtype == np.float32 and np.allclose(d[4], [0, 0, 1])
    v = torch.as_tensor(V[:4], dtype=torch.float32).requires_grad_(True)
    vertex_normals(v, torch.as_tensor(F))[:, 2].sum().backward()
    assert v.grad is not None and torch.isfinite(v.grad).all()
    with pytest.raises(SkinfreeError, match="must be"):
        vertex_normals(np.zeros((4, 2)), F)


def test_neighbour_mean_is_row_stochastic_and_keeps_lone_vertices():
    op = neighbour_mean(F, len(V))
    assert np.allclose(np.asarray(op.sum(1)).ravel(), 1.0)
    assert op[4, 4] == 1.0 and np.allclose(op @ V[:, 0], [0.5, 1 / 3, 2 / 3, 0.5, 5.0])
