"""Built-in garment templates fitted to the body's rest pose (A-pose).

Tight garments (t-shirt, pants) are cut from the body surface by skinning weight and height, offset along the
normals, smoothed and pushed out; loose ones (skirt, dress) are flared ring grids hung from the waist or chest.
"""

from __future__ import annotations

from typing import Callable

import numpy as np
from scipy.spatial import cKDTree

from skinfree.body.base import BodyModel
from skinfree.errors import SkinfreeError
from skinfree.garments.fitting import (
    body_trimesh,
    boundary_loops,
    push_out,
    remesh,
    ring_grid_faces,
    smooth,
    submesh_from_vertex_mask,
)
from skinfree.garments.template import GarmentTemplate

TORSO_BONES = ("spine01", "spine02", "spine03", "spine04", "spine05", "clavicle.L", "clavicle.R",
               "shoulder01.L", "shoulder01.R", "pelvis.L", "pelvis.R", "root")
SLEEVE_BONES = ("upperarm01.L", "upperarm01.R")
LEG_BONES = ("pelvis.L", "pelvis.R", "upperleg01.L", "upperleg01.R", "upperleg02.L", "upperleg02.R",
             "lowerleg01.L", "lowerleg01.R", "root")


def _weight(body: BodyModel, bones: tuple[str, ...]) -> np.ndarray:
    w = body.skinning_weights.numpy()
    return w[:, [body.bone_index(b) for b in bones]].sum(1)


def _offset_surface(body: BodyModel, keep: np.ndarray, rest: np.ndarray, offset: float, clearance: float):
    faces = body.faces.numpy()
    bm = body_trimesh(rest, faces)
    v, f, src = submesh_from_vertex_mask(rest, faces, keep)
    normals = bm.vertex_normals[src]
    v = v + normals * offset
    v = smooth(v, f, iterations=15)
    v = push_out(v, bm, clearance)
    return v.astype(np.float32), f, src


def _pins_to_body(vertices: np.ndarray, pins: np.ndarray, rest: np.ndarray) -> np.ndarray:
    return cKDTree(rest).query(vertices[pins])[1].astype(np.int64)


def _bone_heads(body: BodyModel, shape, names: tuple[str, ...]) -> np.ndarray:
    """(len(names), 3) rest-pose bone head positions in metres."""
    import torch

    out = body.forward(torch.zeros(1, len(body.bone_names), 3), None, shape)
    t = out.bone_transforms[0, :, :3, 3].numpy().astype(np.float64)
    return t[[body.bone_index(n) for n in names]]


def _polyline_foot(v: np.ndarray, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Nearest point on the polyline ``pts`` (K, 3) for each of ``v`` (N, 3), and its arc-length
    fraction in [0, 1]."""
    seg = pts[1:] - pts[:-1]
    seg_len = np.linalg.norm(seg, axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    best_d = np.full(len(v), np.inf)
    foot = np.zeros_like(v)
    frac = np.zeros(len(v))
    for k in range(len(seg)):
        t = np.clip(((v - pts[k]) @ seg[k]) / seg_len[k] ** 2, 0.0, 1.0)
        p = pts[k] + t[:, None] * seg[k]
        d = np.linalg.norm(v - p, axis=1)
        better = d < best_d
        best_d[better], foot[better] = d[better], p[better]
        frac[better] = (cum[k] + t[better] * seg_len[k]) / cum[-1]
    return foot, frac


def _loosen_around(v: np.ndarray, axis_pts: np.ndarray, amount: np.ndarray) -> np.ndarray:
    """Move each vertex ``amount`` (N,) metres away from the limb axis (a polyline)."""
    foot, _ = _polyline_foot(v, axis_pts)
    r = v - foot
    r /= np.linalg.norm(r, axis=1, keepdims=True) + 1e-12
    return v + r * amount[:, None]


def _subdivide(v: np.ndarray, f: np.ndarray, attr: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """One midpoint subdivision (4 triangles per face), carrying a per-vertex attribute (N,)."""
    import trimesh

    nv, nf, attrs = trimesh.remesh.subdivide(v, f, vertex_attributes={"a": attr})
    return np.asarray(nv), np.asarray(nf), np.asarray(attrs["a"])


def _orient_loop(faces: np.ndarray, loop: np.ndarray) -> np.ndarray:
    """``loop`` ordered so that the faces hold its edges as loop[k] -> loop[k+1] (consistent winding for
    faces added on the other side)."""
    directed = {(int(a), int(b)) for f in faces for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0]))}
    return loop if (int(loop[0]), int(loop[1])) in directed else loop[::-1].copy()


def _hanging_tube(
    top: np.ndarray,
    top_index: np.ndarray,
    first_new: int,
    hem_z: float,
    spacing: float,
    radius_at: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    centre: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Rings hanging from a boundary loop down to a flat hem.

    Args:
        top: (n, 3) loop positions (ordered, see :func:`_orient_loop`).
        top_index: (n,) their vertex indices in the mesh the tube is stitched to.
        first_new: index the tube's own vertices start at.
        hem_z: height of the free hem (m).
        spacing: ring spacing (m).
        radius_at: (angles (n,), z (n,), s (n,) in [0, 1] from loop to hem) -> radius (n,) about ``centre``.
        centre: (2,) xy of the tube axis.

    Returns:
        new vertices (R*n, 3) and faces joining loop, rings and hem.
    """
    n = len(top)
    d = top[:, :2] - centre
    ang = np.arctan2(d[:, 1], d[:, 0])
    rings = max(2, int(np.ceil((top[:, 2].mean() - hem_z) / spacing)))
    verts = []
    for r in range(1, rings + 1):
        s = np.full(n, r / rings)
        z = top[:, 2] + (hem_z - top[:, 2]) * s
        rad = radius_at(ang, z, s)
        verts.append(np.stack([centre[0] + rad * np.cos(ang), centre[1] + rad * np.sin(ang), z], 1))
    idx = [np.asarray(top_index)] + [first_new + r * n + np.arange(n) for r in range(rings)]
    faces = []
    for r in range(rings):
        a, c = idx[r], idx[r + 1]
        b, dd = np.roll(a, -1), np.roll(c, -1)
        # loop edges run a -> b in the faces above, so the faces below hold b -> a
        faces.append(np.stack([a, c, b], 1))
        faces.append(np.stack([b, c, dd], 1))
    return np.concatenate(verts), np.concatenate(faces)


def tshirt(
    body: BodyModel,
    shape: np.ndarray | None = None,
    *,
    hem_z: float = -0.11,
    yoke_z: float = 0.2,
    offset: float = 0.012,
    hem_ease: float = 0.03,
    sleeve_ease: float = 0.03,
    edge: float = 0.014,
) -> GarmentTemplate:
    """A loose short-sleeved t-shirt hanging to the hips with a free hem.

    The yoke (shoulders, upper chest, sleeves, neckline) follows the body surface at ``offset`` (m); the
    sleeves stand off the arm by up to ``sleeve_ease`` at their free hem. Below ``yoke_z`` the body hangs as a
    tube that falls straight from the chest (never inside the belly or hips) and widens by ``hem_ease`` towards
    the hem at ``hem_z`` (m, the pelvis is at 0). The mesh is remeshed to uniform triangles of ``edge`` (m)
    (1.4 cm: about 3.5k vertices). The collar is pinned.
    """
    rest = body.rest_vertices(shape).numpy().astype(np.float64)
    faces = body.faces.numpy()
    z = rest[:, 2]
    torso = _weight(body, TORSO_BONES)
    sleeve = _weight(body, SLEEVE_BONES)
    neck = _weight(body, ("neck01", "neck02", "neck03", "head"))
    keep = ((torso + sleeve) > 0.6) & (neck < 0.25) & (z > yoke_z) & (sleeve < 0.97)
    bm = body_trimesh(rest, faces)
    v, f, src = submesh_from_vertex_mask(rest, faces, keep)
    v = v + bm.vertex_normals[src] * offset
    w_sleeve = sleeve[src]
    v, f, w_sleeve = _subdivide(v, f, w_sleeve)  # a smooth shape to remesh from
    for side in ("L", "R"):
        axis = _bone_heads(body, shape, (f"shoulder01.{side}", f"upperarm01.{side}", f"lowerarm01.{side}"))
        on_side = np.sign(v[:, 0]) == (1.0 if side == "L" else -1.0)
        _, frac = _polyline_foot(v, axis)
        # loosest at the free hem, none where the sleeve meets the shoulder
        amount = sleeve_ease * np.clip((frac - 0.2) / 0.5, 0.0, 1.0) ** 1.5 * np.clip(w_sleeve * 1.5, 0, 1)
        v = np.where(on_side[:, None], _loosen_around(v, axis, amount), v)
    v = smooth(v, f, iterations=8)

    loops = boundary_loops(f)
    bottom = _orient_loop(f, min(loops, key=lambda l: v[l, 2].mean()))
    centre = v[bottom, :2].mean(0)
    trunk = (_weight(body, TORSO_BONES + LEG_BONES) > 0.5) & ~(_weight(body, SLEEVE_BONES + (
        "upperarm02.L", "upperarm02.R", "lowerarm01.L", "lowerarm01.R", "lowerarm02.L", "lowerarm02.R",
        "wrist.L", "wrist.R")) > 0.05)
    d0 = v[bottom, :2] - centre
    top_r = np.linalg.norm(d0, axis=1)
    top_ang = np.arctan2(d0[:, 1], d0[:, 0])
    order = np.argsort(top_ang)
    cache: dict[float, np.ndarray] = {}

    def body_radius(ang: np.ndarray, zz: float) -> np.ndarray:
        key = round(float(zz), 3)
        if key not in cache:
            grid = np.linspace(-np.pi, np.pi, 73)
            _, rr = _cross_section_radius(rest, trunk, zz, grid, centre=centre)
            cache[key] = rr
        return np.interp(ang, np.linspace(-np.pi, np.pi, 73), cache[key])

    def radius_at(ang, zz, s):
        straight = np.interp(ang, top_ang[order], top_r[order], period=2 * np.pi)
        clear = body_radius(ang, float(zz.mean())) + offset
        return np.maximum(straight + hem_ease * s ** 1.5, clear)

    spacing = float(np.linalg.norm(v[bottom] - v[np.roll(bottom, -1)], axis=1).mean())
    tv, tf = _hanging_tube(v[bottom], bottom, len(v), hem_z, spacing, radius_at, centre)
    v, f = remesh(np.concatenate([v, tv]), np.concatenate([f, tf]), edge)
    v = push_out(v, bm, 0.008).astype(np.float32)
    loops = boundary_loops(f)
    # the collar band is sewn stiff around the neck: pinning every third vertex let the neckline stretch
    # by a third under the shirt's weight
    pins = max(loops, key=lambda l: v[l, 2].mean())
    return GarmentTemplate("tshirt", "tshirt", v, f, pins, _pins_to_body(v, pins, rest), False, shape,
                           fabric="cotton_jersey")


def pants(
    body: BodyModel,
    shape: np.ndarray | None = None,
    *,
    offset: float = 0.01,
    thigh_ease: float = 0.02,
    hem_ease: float = 0.035,
    hem_z: float = -0.75,
    edge: float = 0.015,
) -> GarmentTemplate:
    """Straight-leg trousers from the waist to above the ankle, waistband pinned, free hems.

    The seat and waist follow the body at ``offset`` (m); each leg stands off its bone axis by
    ``thigh_ease`` from mid-thigh, growing to ``hem_ease`` at the free hem at ``hem_z``, so the leg hangs
    nearly straight. Remeshed to uniform triangles of ``edge`` (m) (1.5 cm: about 3k vertices).
    """
    rest = body.rest_vertices(shape).numpy().astype(np.float64)
    faces = body.faces.numpy()
    z = rest[:, 2]
    legs = _weight(body, LEG_BONES)
    feet = _weight(body, ("foot.L", "foot.R"))
    legs = legs + _weight(body, ("spine05", "lowerleg02.L", "lowerleg02.R"))  # crotch and shin
    keep = (legs > 0.5) & (feet < 0.5) & (z < 0.06) & (z > hem_z)
    bm = body_trimesh(rest, faces)
    v, f, src = submesh_from_vertex_mask(rest, faces, keep)
    v = v + bm.vertex_normals[src] * offset
    for loop in boundary_loops(f):
        if v[loop, 2].mean() < -0.3:  # a straight hem instead of the mesh's jagged cut
            v[loop, 2] = v[loop, 2].max()
    v, f, _ = _subdivide(v, f, np.zeros(len(v)))
    for side, sign in (("L", 1.0), ("R", -1.0)):
        axis = _bone_heads(body, shape, (f"upperleg01.{side}", f"lowerleg01.{side}", f"foot.{side}"))
        axis[-1, 2] = hem_z
        _, frac = _polyline_foot(v, axis)
        # no ease at the crotch (the legs would cross), thigh ease from mid-thigh, widest at the hem
        ease = np.interp(frac, [0.1, 0.3, 1.0], [0.0, thigh_ease, hem_ease])
        on_side = (v[:, 0] * sign > 0) & (v[:, 2] < -0.02)
        v = np.where(on_side[:, None], _loosen_around(v, axis, ease), v)
    v = smooth(v, f, iterations=10)
    v, f = remesh(v, f, edge)
    v = push_out(v, bm, 0.008).astype(np.float32)
    loops = boundary_loops(f)
    waist = max(loops, key=lambda l: v[l, 2].mean())
    return GarmentTemplate("pants", "pants", v, f, waist, _pins_to_body(v, waist, rest), False, shape,
                           fabric="woven_cotton")


def _cross_section_radius(rest: np.ndarray, mask: np.ndarray, z: float, angles: np.ndarray, band: float = 0.02,
                          centre: np.ndarray | None = None):
    """Per-angle outer radius of the body slice |z - z0| < band (``mask`` vertices only) and its xy centre.

    Without ``centre`` the slice's mean is the centre and an angle without body takes the slice's largest
    radius; about a given ``centre`` such an angle has radius 0 (nothing to clear there).
    """
    sel = mask & (np.abs(rest[:, 2] - z) < band)
    pts = rest[sel, :2]
    if centre is None:
        c, empty = pts.mean(0), None
    else:
        c, empty = np.asarray(centre), 0.0
    if len(pts) == 0:
        return c, np.zeros(len(angles))
    d = pts - c
    ang = np.arctan2(d[:, 1], d[:, 0])
    rad = np.linalg.norm(d, axis=1)
    out = np.zeros(len(angles))
    for i, a in enumerate(angles):
        diff = np.abs(np.angle(np.exp(1j * (ang - a))))
        near = diff < (np.pi / len(angles)) * 2.0
        out[i] = rad[near].max() if near.any() else (rad.max() if empty is None else empty)
    return c, out


def _flared_tube(
    body: BodyModel,
    shape,
    name: str,
    garment_type: str,
    top_z: float,
    fit_bottom_z: float,
    hem_z: float,
    flare: float,
    n_around: int,
    ring_spacing: float,
) -> GarmentTemplate:
    rest = body.rest_vertices(shape).numpy().astype(np.float64)
    trunk = _weight(body, TORSO_BONES + ("upperleg01.L", "upperleg01.R")) > 0.5
    arms = _weight(body, ("upperarm01.L", "upperarm01.R", "upperarm02.L", "upperarm02.R")) > 0.2
    legs = _weight(body, LEG_BONES) > 0.5
    trunk = (trunk | legs) & ~arms
    angles = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    zs = np.arange(top_z, hem_z - 1e-9, -ring_spacing)
    rings = []
    r_fit = None
    for z in zs:
        if z >= fit_bottom_z:
            # the fitted part follows the trunk slice (both legs together below the crotch)
            c, r = _cross_section_radius(rest, trunk, z, angles)
            r_fit, c_fit = r + 0.012, c
            ring_r, ring_c = r_fit, c
        else:
            t = (fit_bottom_z - z) / max(fit_bottom_z - hem_z, 1e-6)
            ring_r = r_fit * (1.0 + flare * t) + 0.01 * t
            ring_c = c_fit
        rings.append(np.stack([ring_c[0] + ring_r * np.cos(angles), ring_c[1] + ring_r * np.sin(angles),
                               np.full(n_around, z)], 1))
    v = np.concatenate(rings)
    f = ring_grid_faces(n_around, len(zs))
    v = smooth(v, f, iterations=5)
    v = push_out(v, body_trimesh(rest, body.faces.numpy()), 0.009)
    v = v.astype(np.float32)
    pins = np.arange(n_around, dtype=np.int64)
    fabric = "woven_cotton" if garment_type == "skirt" else "cotton_jersey"
    return GarmentTemplate(name, garment_type, v, f, pins, _pins_to_body(v, pins, rest), True, shape, fabric=fabric)


def skirt(body: BodyModel, shape: np.ndarray | None = None, *, length: float = 0.42, flare: float = 0.45,
          n_around: int = 80, ring_spacing: float = 0.018, name: str = "skirt") -> GarmentTemplate:
    """An A-line skirt from the waist, waistband pinned."""
    top = 0.06
    return _flared_tube(body, shape, name, "skirt", top, top - 0.12, top - length, flare, n_around, ring_spacing)


def dress(body: BodyModel, shape: np.ndarray | None = None, *, length: float = 0.95, flare: float = 0.7,
          n_around: int = 64, ring_spacing: float = 0.025, name: str = "dress") -> GarmentTemplate:
    """A loose strapless dress from the chest to below the knees, top edge pinned."""
    top = 0.36
    return _flared_tube(body, shape, name, "dress", top, -0.02, top - length, flare, n_around, ring_spacing)


# a built-in garment goes by its builder's name, which is also the name of the template it builds
BUILTIN: dict[str, Callable[..., GarmentTemplate]] = {f.__name__: f for f in (tshirt, pants, skirt, dress)}


def builtin_names() -> list[str]:
    return list(BUILTIN)


def make_builtin(name: str, body: BodyModel, shape: np.ndarray | None = None, **kwargs) -> GarmentTemplate:
    """Build the built-in garment ``name`` (one of :func:`builtin_names`) for ``body`` at ``shape``."""
    if name not in BUILTIN:
        raise SkinfreeError(f"unknown garment {name!r} (built-in: {', '.join(BUILTIN)}; or give a mesh file)")
    return BUILTIN[name](body, shape, **kwargs)
