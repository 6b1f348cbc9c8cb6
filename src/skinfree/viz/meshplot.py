"""Shaded orthographic mesh drawings with matplotlib (painter's algorithm), for previews and reports."""

from __future__ import annotations

import os
from typing import Sequence

import matplotlib
from skinfree.io import atomic_path

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.collections import PolyCollection  # noqa: E402

# view name -> (screen-x axis, screen-y axis, towards-viewer axis) in the z-up, body-faces--y world
VIEWS = {
    "front": (np.array([1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, -1.0, 0])),
    "back": (np.array([-1.0, 0, 0]), np.array([0, 0, 1.0]), np.array([0, 1.0, 0])),
    "side": (np.array([0, -1.0, 0]), np.array([0, 0, 1.0]), np.array([-1.0, 0, 0])),
}


def draw_meshes(
    ax,
    meshes: Sequence[tuple[np.ndarray, np.ndarray, tuple[float, float, float] | np.ndarray]],
    view: str = "front",
    depth_bias: Sequence[float] | None = None,
) -> None:
    """Draw meshes [(vertices (N,3), faces (F,3), rgb or per-face (F,3) colours)] into ``ax``.

    ``depth_bias`` (m, one per mesh) moves a mesh towards the viewer when sorting: cloth lying a few mm off the
    skin otherwise loses the painter's sort to body triangles behind it (skin-coloured speckles).
    """
    sx, sy, sz = VIEWS[view]
    light = sz * 0.8 + sy * 0.4 + sx * 0.2
    light /= np.linalg.norm(light)
    polys, cols, depth = [], [], []
    bias = list(depth_bias) if depth_bias is not None else [0.0] * len(meshes)
    for (v, f, color), b in zip(meshes, bias):
        v = np.asarray(v, np.float64)
        f = np.asarray(f)
        tri = v[f]
        n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        n /= np.linalg.norm(n, axis=1, keepdims=True) + 1e-12
        shade = 0.25 + 0.75 * np.abs(n @ light)
        base = np.broadcast_to(np.asarray(color, np.float64), (len(f), 3))
        polys.append(np.stack([tri @ sx, tri @ sy], -1))
        cols.append(np.clip(base * shade[:, None], 0, 1))
        depth.append((tri @ sz).mean(1) + b)
    polys = np.concatenate(polys)
    cols = np.concatenate(cols)
    order = np.argsort(np.concatenate(depth))
    ax.add_collection(PolyCollection(polys[order], facecolors=cols[order], edgecolors="none", antialiased=False))
    allp = polys.reshape(-1, 2)
    lo, hi = allp.min(0), allp.max(0)
    pad = 0.03 * (hi - lo).max()
    ax.set_xlim(lo[0] - pad, hi[0] + pad)
    ax.set_ylim(lo[1] - pad, hi[1] + pad)
    ax.set_aspect("equal")
    ax.axis("off")


BODY_COLOR = (0.85, 0.72, 0.62)
GARMENT_COLOR = (0.25, 0.45, 0.85)


def save_preview(
    path: str | os.PathLike,
    frames: Sequence[tuple[str, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
    views: Sequence[str] = ("front", "side"),
    dpi: int = 110,
) -> None:
    """Save a grid: one column per (title, body_v, body_f, garment_v, garment_f) frame, one row per view."""
    fig, axes = plt.subplots(len(views), len(frames), figsize=(2.6 * len(frames), 3.6 * len(views)), squeeze=False)
    for c, (title, bv, bf, gv, gf) in enumerate(frames):
        for r, view in enumerate(views):
            draw_meshes(axes[r, c], [(bv, bf, BODY_COLOR), (gv, gf, GARMENT_COLOR)], view, depth_bias=(0.0, 0.02))
            if r == 0:
                axes[r, c].set_title(title, fontsize=8)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
