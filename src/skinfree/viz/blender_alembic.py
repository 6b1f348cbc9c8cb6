"""The Alembic writer that runs inside Blender's Python (``bpy``): a child process of
:func:`skinfree.viz.export.export_abc`, run as ``python -I blender_alembic.py JOB.npz OUT.abc``.

It imports only numpy and bpy (never skinfree), so its Python may be another environment than skinfree's:
bpy 4.5 needs Python 3.11 and numpy < 2. ``JOB.npz`` holds ``fps``, ``parts`` (names, e.g. ``garment``,
``body``) and per part ``<name>_vertices`` ((T, N, 3) float32, metres, z up) and ``<name>_faces`` ((F, 3)).

Each part becomes a mesh object with frame 0's positions and a Mesh Cache modifier that plays a PC2 point
cache of all T frames (one modifier, instead of T shape keys). Blender's Alembic exporter then writes the
evaluated positions at scene frames 0 ... T-1, frame i at time i / fps, turned to y up as Alembic expects.
"""

from __future__ import annotations

import sys
from pathlib import Path

import bpy
import numpy as np


def write_pc2(path: Path, vertices: np.ndarray) -> None:
    """Write (T, N, 3) positions as a PC2 point cache (the header, then T * N little-endian float32 xyz)."""
    t, n, _ = vertices.shape
    with open(path, "wb") as f:
        f.write(b"POINTCACHE2\0")
        f.write(np.array([1, n], "<i4").tobytes())  # version, points
        f.write(np.array([0.0, 1.0], "<f4").tobytes())  # start frame, sample rate (read in TIME mode only)
        f.write(np.array([t], "<i4").tobytes())
        f.write(np.ascontiguousarray(vertices, "<f4").tobytes())


def add_part(scene, name: str, vertices: np.ndarray, faces: np.ndarray, cache: Path) -> None:
    """Link a mesh object ``name`` whose Mesh Cache modifier plays ``vertices`` from ``cache``."""
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices[0].tolist(), [], faces.tolist())
    mesh.shade_smooth()
    mesh.update()
    obj = bpy.data.objects.new(name, mesh)
    scene.collection.objects.link(obj)
    write_pc2(cache, vertices)
    mod = obj.modifiers.new("point cache", "MESH_CACHE")
    mod.cache_format = "PC2"
    mod.filepath = str(cache)
    # FRAME mode: cache sample = scene frame - frame_start, so scene frame i shows frame i
    mod.time_mode, mod.play_mode, mod.frame_start, mod.frame_scale = "FRAME", "SCENE", 0.0, 1.0
    mod.forward_axis, mod.up_axis = "POS_Y", "POS_Z"  # the cache is in the object's own axes: no turn


def main(job_path: str, out_path: str) -> int:
    job = np.load(job_path)
    fps = float(job["fps"])
    parts = [str(p) for p in job["parts"]]
    t = int(job[f"{parts[0]}_vertices"].shape[0])
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    # Blender's rate is an integer over a float base: 29.97 fps is 30 / 1.001
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    scene.frame_start, scene.frame_end = 0, t - 1
    for name in parts:
        add_part(scene, name, job[f"{name}_vertices"], job[f"{name}_faces"], Path(job_path).with_name(f"{name}.pc2"))
    result = bpy.ops.wm.alembic_export(
        filepath=out_path, start=0, end=t - 1, init_scene_frame_range=False, selected=False,
        visible_objects_only=False, flatten=False, uvs=False, normals=True, vcolors=False, face_sets=False,
        apply_subdiv=False, export_hair=False, export_particles=False, global_scale=1.0,
        as_background_job=False, evaluation_mode="RENDER",
    )
    if "FINISHED" not in result:
        print(f"the Alembic exporter returned {sorted(result)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    if len(sys.argv) != 3:
        print("usage: python -I blender_alembic.py JOB.npz OUT.abc", file=sys.stderr)
        sys.exit(2)
    sys.exit(main(sys.argv[1], sys.argv[2]))
