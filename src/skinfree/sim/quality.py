"""Per-frame quality figures of a simulated garment: penetration into the body and stretch."""

from __future__ import annotations

import numpy as np

from skinfree.geometry.sdf import BodySDF


def edge_stretch(vertices: np.ndarray, edges: np.ndarray, rest_lengths: np.ndarray) -> np.ndarray:
    """(E,) edge length / rest length."""
    d = np.linalg.norm(vertices[edges[:, 0]] - vertices[edges[:, 1]], axis=-1)
    return d / np.maximum(rest_lengths, 1e-9)


def frame_quality(
    garment: np.ndarray,
    sdf: BodySDF,
    edges: np.ndarray,
    rest_lengths: np.ndarray,
    inside_tol: float = 0.0,
) -> dict[str, float]:
    """Quality of one frame against a one-frame winding-number :class:`BodySDF`: ``inside_fraction``
    (vertices with SDF < -inside_tol), ``max_depth_m``, ``max_stretch`` (largest edge length / rest length)."""
    d = sdf.query(np.asarray(garment, np.float32)[None])[0][0].numpy()
    return {
        "inside_fraction": float((d < -inside_tol).mean()),
        "max_depth_m": float(max(0.0, -d.min())),
        "max_stretch": float(edge_stretch(garment, edges, rest_lengths).max()),
    }
