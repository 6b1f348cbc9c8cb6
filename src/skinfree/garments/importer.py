"""Import an arbitrary garment mesh (OBJ/PLY/GLB/OFF/STL through trimesh, USD with usd-core) as a template."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import trimesh
from scipy.spatial import cKDTree

from skinfree.body.base import BodyModel
from skinfree.errors import SkinfreeError
from skinfree.garments.fitting import body_trimesh, boundary_loops, push_out
from skinfree.garments.template import GarmentTemplate

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl", ".usd", ".usda", ".usdc", ".usdz")


def _load_usd(path: Path) -> tuple[np.ndarray, np.ndarray]:
    try:
        from pxr import Usd, UsdGeom
    except ImportError:
        raise SkinfreeError(f"{path}: reading USD needs usd-core (pip install 'skinfree[usd]')") from None
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise SkinfreeError(f"{path}: not a readable USD stage")
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            v = np.asarray(mesh.GetPointsAttr().Get(), np.float64)
            counts = np.asarray(mesh.GetFaceVertexCountsAttr().Get())
            idx = np.asarray(mesh.GetFaceVertexIndicesAttr().Get())
            faces, k = [], 0
            for c in counts:
                poly = idx[k : k + c]
                k += c
                if c < 3:
                    continue
                faces += [(poly[0], poly[i], poly[i + 1]) for i in range(1, c - 1)]
            up = UsdGeom.GetStageUpAxis(stage)
            scale = UsdGeom.GetStageMetersPerUnit(stage) or 0.01
            v = v * scale
            if up == "Y":  # y-up -> z-up, front stays -y
                v = np.stack([v[:, 0], -v[:, 2], v[:, 1]], 1)
            return v, np.asarray(faces, np.int64)
    raise SkinfreeError(f"{path}: no mesh in this USD file")


def load_mesh_file(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(vertices (N,3) float64, faces (F,3) int64) of a mesh file; polygons are triangulated by the loader.

    Raises :class:`SkinfreeError` for a missing, unreadable, empty, non-finite or non-surface file.
    """
    path = Path(path)
    if not path.exists():
        raise SkinfreeError(f"garment mesh {path} does not exist")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise SkinfreeError(f"garment mesh {path}: unsupported format {path.suffix!r} ({', '.join(MESH_SUFFIXES)})")
    if path.suffix.lower().startswith(".usd"):
        v, f = _load_usd(path)
    else:
        try:
            loaded = trimesh.load(str(path), process=False)
        except Exception as e:
            raise SkinfreeError(f"garment mesh {path} cannot be read ({type(e).__name__}: {e})") from None
        if isinstance(loaded, trimesh.Scene):
            geoms = [g for g in loaded.dump() if isinstance(g, trimesh.Trimesh)] if loaded.geometry else []
            if not geoms:
                raise SkinfreeError(f"garment mesh {path} holds no triangle surface")
            loaded = trimesh.util.concatenate(geoms)
        if not isinstance(loaded, trimesh.Trimesh):
            raise SkinfreeError(
                f"garment mesh {path} is a {type(loaded).__name__}, not a triangle surface (lines/points are refused)"
            )
        v, f = np.asarray(loaded.vertices, np.float64), np.asarray(loaded.faces, np.int64)
    if len(v) == 0 or len(f) == 0:
        raise SkinfreeError(f"garment mesh {path} is empty (no vertices or no faces)")
    if f.ndim != 2 or f.shape[1] != 3:
        raise SkinfreeError(f"garment mesh {path}: faces are not triangles")
    if not np.isfinite(v).all():
        raise SkinfreeError(f"garment mesh {path} has non-finite vertex coordinates")
    return v, f


def import_garment(
    path: str | os.PathLike,
    body: BodyModel,
    shape: np.ndarray | None = None,
    *,
    name: str | None = None,
    garment_type: str = "custom",
    loose: bool = False,
    units: str = "auto",
    clearance: float = 0.009,
    max_mean_distance: float = 0.15,
) -> GarmentTemplate:
    """Import a garment mesh and fit it to the rest-pose body.

    The mesh is taken to be authored around the body's rest pose (z-up, body facing -y); ``units='auto'``
    reads centimetres when the mesh is over 5 units tall. It is centred horizontally on the body's trunk (and,
    when it lies off the body, slid along z to the height where it fits best),
    vertices inside or too close to the body are pushed out to ``clearance`` (m), and the highest boundary loop
    is pinned (waistband or collar).

    Raises:
        SkinfreeError: bad file, or a mesh whose vertices lie on average farther than ``max_mean_distance``
            (m) from the body after placement.
    """
    v, f = load_mesh_file(path)
    height = np.ptp(v, axis=0).max()
    scale = {"m": 1.0, "cm": 0.01, "mm": 0.001}.get(units)
    if units == "auto":
        scale = 0.01 if height > 5.0 else 1.0
    elif scale is None:
        raise SkinfreeError(f"unknown units {units!r} (m, cm, mm or auto)")
    v = v * scale
    rest = body.rest_vertices(shape).numpy().astype(np.float64)
    trunk = (np.abs(rest[:, 0]) < 0.2) & (rest[:, 2] > -0.3) & (rest[:, 2] < 0.5)
    centre = rest[trunk, :2].mean(0)
    v[:, :2] += centre - v[:, :2].mean(0)
    bm = body_trimesh(rest, body.faces.numpy())
    tree = cKDTree(rest)
    dist = tree.query(v)[0]
    if dist.mean() > 0.05:
        # authored at another height (e.g. around a body standing on a floor at z = 0): slide it along z to
        # where it sits closest to the body
        sub = v[:: max(1, len(v) // 2000)]
        shifts = np.arange(-2.0, 2.0, 0.01)
        cost = [tree.query(sub + [0.0, 0.0, dz])[0].mean() for dz in shifts]
        dz = float(shifts[int(np.argmin(cost))])
        if min(cost) < dist.mean():
            v[:, 2] += dz
            dist = tree.query(v)[0]
    if dist.mean() > max_mean_distance:
        raise SkinfreeError(
            f"garment mesh {path} is far from the body (mean distance {dist.mean() * 100:.0f} cm after centring; "
            "is it in metres and authored around a standing body?)"
        )
    v = push_out(v, bm, clearance).astype(np.float32)
    loops = boundary_loops(f)
    pins = max(loops, key=lambda l: v[l, 2].mean()) if loops else np.zeros(0, np.int64)
    pin_body = cKDTree(rest).query(v[pins])[1] if len(pins) else np.zeros(0, np.int64)
    return GarmentTemplate(name or Path(path).stem, garment_type, v, f, pins, pin_body, loose, shape)
