"""Shared helpers for the render tests: a real-body garment template, a tiny dataset on disk, a ray caster."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from skinfree.body import get_body
from skinfree.garments.template import GarmentTemplate, template_path


def body_garment(name: str = "shirt") -> GarmentTemplate:
    """A torso garment cut from the anny rest body and pushed 1.5 cm out along its normals."""
    from skinfree.geometry.mesh import vertex_normals

    body = get_body()
    v = body.rest_vertices().numpy().astype(np.float64)
    f = body.faces.numpy()
    n = vertex_normals(v, f)
    sel = (v[:, 2] > -0.1) & (v[:, 2] < 0.45) & (np.abs(v[:, 0]) < 0.2)
    faces = f[sel[f].all(1)]
    used = np.unique(faces)
    remap = np.full(len(v), -1)
    remap[used] = np.arange(len(used))
    verts = v[used] + 0.015 * n[used]
    return GarmentTemplate(name, "tshirt", verts.astype(np.float32), remap[faces], body_shape=body.default_shape())


def nearest_body_vertex(template: GarmentTemplate) -> np.ndarray:
    from scipy.spatial import cKDTree

    rest = get_body().rest_vertices().numpy()
    return cKDTree(rest).query(template.vertices)[1]


def make_dataset(root: Path, frames: int = 3, bad: str | None = None) -> Path:
    """A small dataset folder in the generator's layout: one body-derived template, 2 train + 1 test clips.

    Garment frames follow their nearest body vertex (a stand-in for simulation). ``bad``: ``"count"`` writes
    a train clip with one garment vertex too few, ``"nan"`` one with a non-finite vertex.
    """
    body = get_body()
    tmpl = body_garment()
    (root / "clips").mkdir(parents=True, exist_ok=True)
    tmpl.save(template_path(root, tmpl.name))
    near = nearest_body_vertex(tmpl)
    shapes = {"avg": body.default_shape().tolist(), "tall": (body.default_shape() + [0, 0, 0, 0, 0.3, 0]).tolist()}
    rng = np.random.default_rng(0)
    clips = {}
    for k, (shape_id, split) in enumerate([("avg", "train"), ("tall", "train"), ("avg", "test")]):
        cid = f"{tmpl.name}__{shape_id}__m{k}"
        clips[cid] = {"template": tmpl.name, "shape_id": shape_id, "motion": f"m{k}", "split": split, "seed": k}
        poses = np.zeros((frames, len(body.bone_names), 3), np.float32)
        for b in ("upperarm01.L", "upperarm01.R", "spine01", "upperleg01.L"):
            poses[:, body.bone_index(b)] = rng.normal(0, 0.25, (frames, 3))
        poses[:, 0] = np.array([0, 0, 1.0]) * np.linspace(0, 1.5, frames)[:, None]  # turn about z
        trans = rng.normal(0, 0.5, (frames, 3)).astype(np.float32)
        shape = np.asarray(shapes[shape_id], np.float32)
        out = body.forward(torch.from_numpy(poses), torch.from_numpy(trans), shape)
        body_rest = body.rest_vertices(shape).numpy()
        g = tmpl.vertices[None] + (out.vertices.numpy()[:, near] - body_rest[near][None])
        g = g.astype(np.float32)
        if bad == "count" and k == 0:
            g = g[:, :-1]
        if bad == "nan" and k == 0:
            g[1, 5, 0] = np.nan
        np.savez_compressed(
            root / "clips" / f"{cid}.npz",
            poses=poses, root_translation=trans, fps=np.array(30.0), bone_names=np.array(body.bone_names),
            body_shape=shape, garment_vertices=g, q_inside_fraction=np.zeros(frames, np.float32),
        )
    manifest = {
        "format": "skinfree-dataset", "version": 1, "body": "anny",
        "templates": {tmpl.name: {"garment_type": "tshirt"}}, "body_shapes": shapes, "clips": clips,
    }
    (root / "manifest.json").write_text(json.dumps(manifest))
    return root


def moller_trumbore(orig: np.ndarray, dirs: np.ndarray, tri: np.ndarray):
    """Float64 ray-triangle intersection. orig (3,) or (R,3), dirs (R,3), tri (R,3,3) -> t (R,), bary (R,3)."""
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    p = np.cross(dirs, e2)
    det = (e1 * p).sum(1)
    s = orig - tri[:, 0]
    u = (s * p).sum(1) / det
    q = np.cross(s, e1)
    v = (dirs * q).sum(1) / det
    t = (e2 * q).sum(1) / det
    return t, np.stack([1 - u - v, u, v], 1)


def embree_first_hit(vertices: np.ndarray, faces: np.ndarray, camera) -> np.ndarray:
    """(H*W,) triangle id of the first hit of each pixel-centre ray (-1 for a miss), by embree via trimesh."""
    import trimesh

    mesh = trimesh.Trimesh(np.asarray(vertices, np.float64), np.asarray(faces), process=False)
    assert type(mesh.ray).__module__.endswith("ray_pyembree"), "embreex is not active"
    d = camera.ray_directions().reshape(-1, 3)
    o = np.broadcast_to(camera.center, d.shape)
    return mesh.ray.intersects_first(o, d)
