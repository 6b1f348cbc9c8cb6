"""Imports exported files in real Blender (``bpy``) and reports what a Blender user would see; run by the tests
as ``python -I blender_check.py SPEC.json OUT.json`` under a Python that has bpy (numpy and bpy only).

SPEC: ``{"fps": F, "frame": K, "files": [{"kind": "glb"|"usd"|"abc", "path": P, "parts": ["garment", ...]}]}``.
For each file, Blender starts empty with its scene at F fps (as a user sets it to the sequence's rate), imports
the file with its own importer, and steps through the animation's frame range with the depsgraph evaluated at
each frame. Per part (mesh objects named PART or PART_*; the one shown at a frame is the one with a non-zero
world scale, which is how the GLB switches frames), OUT records ``frames`` (how many distinct consecutive
positions the part takes), ``vertices`` (its vertex count) and ``at_frame`` ((N, 3) world positions, metres,
z up, at Blender frame K).
"""

from __future__ import annotations

import json
import sys

import bpy
import numpy as np

IMPORTERS = {
    "glb": lambda p: bpy.ops.import_scene.gltf(filepath=p),
    "usd": lambda p: bpy.ops.wm.usd_import(filepath=p),
    "abc": lambda p: bpy.ops.wm.alembic_import(filepath=p),
}


def frame_range(kind: str) -> tuple[int, int]:
    scene = bpy.context.scene
    if kind == "glb":  # the glTF importer keys actions but leaves the scene's range at its default
        ranges = [a.frame_range for a in bpy.data.actions]
        return int(min(r[0] for r in ranges)), int(max(r[1] for r in ranges))
    return scene.frame_start, scene.frame_end  # the USD and Alembic importers set it from the file


def shown_positions(objects, depsgraph) -> np.ndarray | None:
    """World positions (N, 3) of the one object of ``objects`` shown at the evaluated frame."""
    shown = []
    for obj in objects:
        ev = obj.evaluated_get(depsgraph)
        world = np.array(ev.matrix_world, dtype=np.float64)
        if abs(np.linalg.det(world[:3, :3])) < 1e-12:
            continue
        mesh = ev.to_mesh()
        co = np.empty(len(mesh.vertices) * 3, np.float32)
        mesh.vertices.foreach_get("co", co)
        ev.to_mesh_clear()
        shown.append(co.reshape(-1, 3) @ world[:3, :3].T + world[:3, 3])
    if len(shown) > 1:
        raise RuntimeError(f"{len(shown)} objects shown at once")
    return shown[0] if shown else None


def check(kind: str, path: str, parts: list[str], fps: float, frame: int) -> dict:
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.fps = max(1, round(fps))
    scene.render.fps_base = scene.render.fps / fps
    result = IMPORTERS[kind](path)
    if "FINISHED" not in result:
        raise RuntimeError(f"the {kind} importer returned {sorted(result)}")
    first, last = frame_range(kind)
    meshes = [o for o in scene.objects if o.type == "MESH"]
    out = {"range": [first, last]}
    for part in parts:
        objects = [o for o in meshes if o.name == part or o.name.startswith(part + "_")]
        frames, previous, at_frame = 0, None, None
        for f in range(first, last + 1):
            scene.frame_set(f)
            pos = shown_positions(objects, bpy.context.evaluated_depsgraph_get())
            if pos is not None and (previous is None or pos.shape != previous.shape or not np.array_equal(pos, previous)):
                frames += 1
            previous = pos
            if f == frame:
                at_frame = pos
        out[part] = {"objects": len(objects), "frames": frames,
                     "vertices": None if at_frame is None else len(at_frame),
                     "at_frame": None if at_frame is None else at_frame.tolist()}
    return out


def main(spec_path: str, out_path: str) -> int:
    with open(spec_path) as f:
        spec = json.load(f)
    report = [check(s["kind"], s["path"], s["parts"], spec["fps"], spec["frame"]) for s in spec["files"]]
    with open(out_path, "w") as f:
        json.dump(report, f)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1], sys.argv[2]))
