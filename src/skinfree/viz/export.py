"""Exports of a garment sequence: OBJ/PLY per frame, one animated GLB, USD and Alembic caches, comparison videos.

The GLB (glTF 2.0 binary) holds one mesh per frame, each under its own node, and one animation whose
STEP-interpolated ``scale`` channels show exactly one frame node at a time (scale 1, the others 0).
glTF viewers (three.js / <model-viewer>, Blender, Windows 3D Viewer...) play it; ``trimesh.load`` gives a
Scene with one geometry per frame (``garment_0000``...) whose vertices are the sequence's, unchanged (the
z-up -> glTF y-up turn is a rotation on the root node, not baked into the vertices).

The USD stage (usd-core) and the Alembic archive (written by Blender's own exporter, ``bpy``) are point caches:
one mesh per part whose vertex positions change from frame to frame, which is what animation tools read cloth as.
Both need an extra (``pip install 'skinfree[usd]'``, ``'skinfree[abc]'``); without it the export is refused in
one line that names the extra.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import os
import shutil
import struct
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path, atomic_write_bytes
from skinfree.viz.meshplot import BODY_COLOR, GARMENT_COLOR
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.video import render_comparison_video
from skinfree.viz.zbuffer import vertex_normals

EXPORT_FORMATS = ("obj", "ply", "glb", "usd", "abc", "mp4", "gif")
# file endings a single-file format accepts for --out (USD: .usd and .usdc are binary crate files, .usda text)
_SUFFIXES = {"usd": (".usd", ".usdc", ".usda")}
# a Python that has bpy, for when skinfree's own has not (bpy 4.5 needs Python 3.11 and numpy < 2)
BLENDER_PYTHON_ENV = "SKINFREE_BLENDER_PYTHON"
_ALEMBIC_WRITER = Path(__file__).with_name("blender_alembic.py")

# glTF constants
_FLOAT, _UINT = 5126, 5125
_ARRAY_BUFFER, _ELEMENT_ARRAY_BUFFER = 34962, 34963
_TRIANGLES = 4
_Z_UP_TO_Y_UP = [-(0.5**0.5), 0.0, 0.0, 0.5**0.5]  # quaternion (x, y, z, w): -90 degrees about x


def _frame_names(prefix: str, t: int) -> list[str]:
    width = max(4, len(str(t - 1)))
    return [f"{prefix}_{i:0{width}d}" for i in range(t)]


def _per_frame(seq: GarmentSequence, out_dir, file_type: str, with_body: bool) -> list[Path]:
    import trimesh

    if not isinstance(seq, GarmentSequence):
        raise SkinfreeError(f"expected a GarmentSequence, got {type(seq).__name__}")
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise SkinfreeError(f"{out_dir} exists and is not a folder")
    if with_body and not seq.has_body:
        raise SkinfreeError(f"sequence {seq.name!r} has no body to export")
    parts = [("garment", seq.vertices, seq.faces)]
    if with_body:
        parts.append(("body", seq.body_vertices, seq.body_faces))
    written = []
    for prefix, verts, faces in parts:
        for name, v in zip(_frame_names(prefix, seq.num_frames), verts):
            mesh = trimesh.Trimesh(v.astype(np.float64), faces, process=False, validate=False)
            data = mesh.export(file_type=file_type, **({"include_normals": False} if file_type == "obj" else {}))
            path = out_dir / f"{name}.{file_type}"
            atomic_write_bytes(path, data.encode("utf-8") if isinstance(data, str) else data)
            written.append(path)
    return written


def export_obj(seq: GarmentSequence, out_dir: str | os.PathLike, with_body: bool = False) -> list[Path]:
    """Write ``out_dir/garment_0000.obj``... one Wavefront OBJ per frame (metres, z up); returns the paths.

    ``with_body`` also writes ``body_0000.obj``... (the sequence must have a body).
    """
    return _per_frame(seq, out_dir, "obj", with_body)


def export_ply(seq: GarmentSequence, out_dir: str | os.PathLike, with_body: bool = False) -> list[Path]:
    """Write ``out_dir/garment_0000.ply``... one binary PLY per frame (metres, z up); returns the paths."""
    return _per_frame(seq, out_dir, "ply", with_body)


class _GlbBuilder:
    """Accumulates binary data, buffer views and accessors of one glTF buffer."""

    def __init__(self) -> None:
        self.chunks: list[bytes] = []
        self.size = 0
        self.views: list[dict] = []
        self.accessors: list[dict] = []

    def add(self, array: np.ndarray, kind: str, target: int | None = None, minmax: bool = False) -> int:
        a = np.ascontiguousarray(array)
        comp = _UINT if a.dtype == np.uint32 else _FLOAT
        data = a.tobytes()
        view = {"buffer": 0, "byteOffset": self.size, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        self.views.append(view)
        self.chunks.append(data)
        self.size += len(data)
        pad = (-self.size) % 4
        if pad:
            self.chunks.append(b"\0" * pad)
            self.size += pad
        acc = {"bufferView": len(self.views) - 1, "componentType": comp, "count": int(a.shape[0]), "type": kind}
        if minmax:
            flat = a.reshape(a.shape[0], -1)
            acc["min"] = [float(x) for x in flat.min(0)]
            acc["max"] = [float(x) for x in flat.max(0)]
        self.accessors.append(acc)
        return len(self.accessors) - 1


def export_glb(
    seq: GarmentSequence,
    path: str | os.PathLike,
    with_body: bool = False,
    normals: bool = True,
) -> Path:
    """Write the sequence as one animated glTF 2.0 binary (``.glb``); returns the path.

    Layout: a root node ``sequence`` (turning z-up to glTF's y-up) whose children are one node per frame,
    ``garment_0000``... each with its own mesh of N vertices (and, with ``with_body``, ``body_0000``...).
    One animation, ``play``, keys each frame node's scale to 1 during its frame [i/fps, (i+1)/fps) and to
    0 otherwise (STEP interpolation), so viewers show one frame at a time at the sequence's rate; a viewer
    that ignores animations shows frame 0. ``normals`` adds smooth per-vertex normals (viewers shade
    without them too, faceted). The scene's ``extras`` hold ``fps``, ``num_frames`` and ``name``.
    """
    if not isinstance(seq, GarmentSequence):
        raise SkinfreeError(f"expected a GarmentSequence, got {type(seq).__name__}")
    if with_body and not seq.has_body:
        raise SkinfreeError(f"sequence {seq.name!r} has no body to export")
    t = seq.num_frames
    b = _GlbBuilder()
    parts = [("garment", seq.vertices, seq.faces, GARMENT_COLOR)]
    if with_body:
        parts.append(("body", seq.body_vertices, seq.body_faces, BODY_COLOR))
    materials, meshes, nodes, frame_nodes = [], [], [], []
    for m, (prefix, verts, faces, color) in enumerate(parts):
        materials.append({
            "name": prefix,
            "doubleSided": True,  # cloth is one layer thick: both sides are seen
            "pbrMetallicRoughness": {"baseColorFactor": [*map(float, color), 1.0], "metallicFactor": 0.0,
                                     "roughnessFactor": 0.8},
        })
        idx = b.add(faces.astype(np.uint32).reshape(-1), "SCALAR", _ELEMENT_ARRAY_BUFFER)
        for i, name in enumerate(_frame_names(prefix, t)):
            attrs = {"POSITION": b.add(verts[i].astype(np.float32), "VEC3", _ARRAY_BUFFER, minmax=True)}
            if normals:
                attrs["NORMAL"] = b.add(vertex_normals(verts[i], faces), "VEC3", _ARRAY_BUFFER)
            meshes.append({"name": name, "primitives": [
                {"attributes": attrs, "indices": idx, "material": m, "mode": _TRIANGLES}]})
            nodes.append({"name": name, "mesh": len(meshes) - 1, "scale": [1.0, 1.0, 1.0] if i == 0 else [0.0] * 3})
            frame_nodes.append((len(nodes) - 1, i))

    samplers, channels = _frame_channels(b, frame_nodes, t, seq.fps)
    nodes.append({"name": "sequence", "rotation": _Z_UP_TO_Y_UP, "children": list(range(len(nodes)))})

    gltf = {
        "asset": {"version": "2.0", "generator": "skinfree"},
        "scene": 0,
        "scenes": [{"name": seq.name, "nodes": [len(nodes) - 1],
                    "extras": {"fps": seq.fps, "num_frames": t, "name": seq.name}}],
        "nodes": nodes,
        "meshes": meshes,
        "materials": materials,
        "animations": [{"name": "play", "samplers": samplers, "channels": channels}],
        "accessors": b.accessors,
        "bufferViews": b.views,
        "buffers": [{"byteLength": b.size}],
    }
    return _write_glb(Path(path), gltf, b)


def _frame_channels(b: "_GlbBuilder", frame_nodes: list[tuple[int, int]], t: int, fps: float):
    """The ``play`` animation's samplers and channels: each frame node hidden from 0, shown at i/fps, hidden again
    at (i+1)/fps; the last one stays shown until t/fps so that the animation lasts t frames."""
    samplers, channels = [], []
    one, zero = [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]
    for node, i in frame_nodes:
        times = ([0.0] if i > 0 else []) + [i / fps, (i + 1) / fps]
        values = ([zero] if i > 0 else []) + [one, one if i == t - 1 else zero]
        inp = b.add(np.asarray(times, np.float32), "SCALAR", minmax=True)
        out = b.add(np.asarray(values, np.float32), "VEC3")
        samplers.append({"input": inp, "output": out, "interpolation": "STEP"})
        channels.append({"sampler": len(samplers) - 1, "target": {"node": node, "path": "scale"}})
    return samplers, channels


def _write_glb(path: Path, gltf: dict, b: "_GlbBuilder") -> Path:
    """The GLB container: header, the JSON chunk (padded to 4 bytes) and the binary chunk, written atomically."""
    js = json.dumps(gltf, separators=(",", ":")).encode("utf-8")
    js += b" " * ((-len(js)) % 4)
    total = 12 + 8 + len(js) + 8 + b.size
    if total >= 2**32:
        raise SkinfreeError(f"the GLB would be {total / 2**30:.1f} GiB, over glTF's 4 GiB limit; export fewer frames")
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            f.write(struct.pack("<4sII", b"glTF", 2, total))
            f.write(struct.pack("<I4s", len(js), b"JSON"))
            f.write(js)
            f.write(struct.pack("<I4s", b.size, b"BIN\0"))
            for c in b.chunks:
                f.write(c)
    return path


def _cache_parts(seq: GarmentSequence, with_body: bool) -> list[tuple[str, np.ndarray, np.ndarray, tuple]]:
    """(name, (T, N, 3) float32 vertices in metres, (F, 3) faces, RGB colour) of each part a cache holds."""
    if not isinstance(seq, GarmentSequence):
        raise SkinfreeError(f"expected a GarmentSequence, got {type(seq).__name__}")
    if with_body and not seq.has_body:
        raise SkinfreeError(f"sequence {seq.name!r} has no body to export")
    parts = [("garment", seq.vertices, seq.faces, GARMENT_COLOR)]
    if with_body:
        parts.append(("body", seq.body_vertices, seq.body_faces, BODY_COLOR))
    return parts


def export_usd(seq: GarmentSequence, path: str | os.PathLike, with_body: bool = False) -> Path:
    """Write the sequence as a USD stage of time-sampled meshes; returns the path.

    Layout: ``/sequence`` (an Xform, the default prim) holds ``garment`` and, with ``with_body``, ``body``:
    each a ``UsdGeom.Mesh`` of triangles whose ``points`` ((N, 3), metres) and ``extent`` have one time sample
    per frame, time code i = frame i (0 ... T-1). The stage is z up (``upAxis`` Z, the sequence's own frame,
    so no turn is applied), ``metersPerUnit`` 1, ``timeCodesPerSecond`` = ``framesPerSecond`` = the
    sequence's fps. ``path`` ending in ``.usda`` gives text, ``.usd`` / ``.usdc`` the binary crate format.

    Raises:
        SkinfreeError: usd-core is not installed (the message names the extra), or no body to export.
    """
    parts = _cache_parts(seq, with_body)
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, Vt
    except ImportError:
        raise SkinfreeError("--format usd needs usd-core, which is not installed: pip install 'skinfree[usd]'") from None
    path = Path(path)
    t = seq.num_frames
    # an anonymous layer exported at the end: Usd.Stage.CreateNew refuses the temporary file that already exists
    stage = Usd.Stage.Open(Sdf.Layer.CreateAnonymous(".usda"))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetTimeCodesPerSecond(seq.fps)
    stage.SetFramesPerSecond(seq.fps)
    stage.SetStartTimeCode(0)
    stage.SetEndTimeCode(t - 1)
    root = UsdGeom.Xform.Define(stage, "/sequence")
    stage.SetDefaultPrim(root.GetPrim())
    stage.GetRootLayer().customLayerData = {"name": seq.name, "fps": float(seq.fps), "num_frames": t}
    for name, verts, faces, color in parts:
        mesh = UsdGeom.Mesh.Define(stage, f"/sequence/{name}")
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(len(faces), 3, np.int32)))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(faces.astype(np.int32).reshape(-1)))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)  # a simulation mesh, not a subdivision cage
        mesh.CreateDoubleSidedAttr(name == "garment")  # cloth is one layer thick: both sides are seen
        mesh.CreateDisplayColorPrimvar(UsdGeom.Tokens.constant).Set(Vt.Vec3fArray([Gf.Vec3f(*map(float, color))]))
        points, extent = mesh.CreatePointsAttr(), mesh.CreateExtentAttr()
        for i in range(t):
            v = np.ascontiguousarray(verts[i], dtype=np.float32)
            points.Set(Vt.Vec3fArray.FromNumpy(v), Usd.TimeCode(i))
            extent.Set(Vt.Vec3fArray.FromNumpy(np.stack([v.min(0), v.max(0)])), Usd.TimeCode(i))
    with atomic_path(path) as tmp:  # its name keeps path's ending, which picks the encoding
        if not stage.GetRootLayer().Export(str(tmp)):
            raise SkinfreeError(f"cannot write {path}: USD refused to export the stage")
    return path


def blender_python() -> str:
    """The Python that runs Blender (``bpy``) for the Alembic export: ``$SKINFREE_BLENDER_PYTHON`` when set,
    else this interpreter when it has bpy.

    Raises:
        SkinfreeError: neither has it (the message names the extra that adds it).
    """
    env = os.environ.get(BLENDER_PYTHON_ENV)
    if env:
        exe = shutil.which(env)
        if exe is None:
            raise SkinfreeError(f"{BLENDER_PYTHON_ENV}={env} is not an executable Python")
        return exe
    if importlib.util.find_spec("bpy") is None:
        raise SkinfreeError("--format abc writes through Blender as a Python module (bpy, for Python 3.11), which "
                            f"is not installed: pip install 'skinfree[abc]' (or set {BLENDER_PYTHON_ENV} to a "
                            "Python that has bpy)")
    return sys.executable


def export_abc(seq: GarmentSequence, path: str | os.PathLike, with_body: bool = False) -> Path:
    """Write the sequence as an Alembic point cache (``.abc``) with Blender's exporter; returns the path.

    The archive holds the objects ``garment`` and, with ``with_body``, ``body``: meshes of triangles whose
    vertex positions are sampled at every frame, frame i at time i / fps (so a scene at the sequence's fps
    shows frame i at frame i). Metres; y up, as Alembic files are (Blender, Maya and Houdini turn it back).
    Blender runs in a child process (see :func:`blender_python`): its libraries and global state stay out
    of this one, and its Python may be another environment.

    Raises:
        SkinfreeError: bpy is not available (the message names the extra), no body, or Blender failed.
    """
    parts = _cache_parts(seq, with_body)
    python = blender_python()
    path = Path(path)
    with tempfile.TemporaryDirectory(prefix="skinfree-abc-") as work, atomic_path(path) as tmp:
        job = Path(work) / "job.npz"
        arrays = {f"{name}_{key}": a for name, verts, faces, _ in parts
                  for key, a in (("vertices", verts.astype(np.float32)), ("faces", faces.astype(np.int32)))}
        np.savez(job, fps=np.float64(seq.fps), parts=np.array([p[0] for p in parts]), **arrays)
        # -I: the writer sees neither this folder's modules nor the caller's PYTHON* variables
        r = subprocess.run([python, "-I", str(_ALEMBIC_WRITER), str(job), str(tmp)],
                           capture_output=True, text=True, check=False)
        if r.returncode != 0 or tmp.stat().st_size == 0:
            lines = [ln for ln in (r.stderr + r.stdout).splitlines() if ln.strip()]
            raise SkinfreeError(f"Blender could not write {path}: {lines[-1] if lines else f'exit {r.returncode}'}")
    return path


def export_sequence(
    seq_path: str | os.PathLike,
    fmt: str,
    out: str | os.PathLike | None = None,
    with_body: bool = False,
    views: tuple[str, ...] = ("front",),
    fps: float | None = None,
    progress: bool = True,
) -> list[Path]:
    """``skinfree export SEQ --format FMT [-o OUT]``: export a sequence file; returns the files written.

    Args:
        seq_path: a sequence ``.npz`` (see :mod:`skinfree.viz.sequence`).
        fmt: ``obj`` | ``ply`` (``OUT`` is a folder, default ``<SEQ stem>_<fmt>/`` beside SEQ), ``glb`` |
            ``usd`` | ``abc`` | ``mp4`` | ``gif`` (``OUT`` is a file, default ``<SEQ stem>.<fmt>`` beside SEQ;
            an existing folder gets ``<SEQ stem>.<fmt>`` inside it; a USD file may also end in ``.usda`` or
            ``.usdc``).
        with_body: also export the body (obj/ply/glb/usd/abc; videos draw it whenever the sequence has one).
        views: video views (``front``, ``back``, ``side``), one row each.
        fps: video/GLB/USD/Alembic playback rate override (default: the sequence's).
        progress: progress bar for videos.
    """
    fmt = str(fmt).lower().lstrip(".")
    if fmt not in EXPORT_FORMATS:
        raise SkinfreeError(f"unknown export format {fmt!r} (choose from {', '.join(EXPORT_FORMATS)})")
    seq_path = Path(seq_path)
    seq = GarmentSequence.load(seq_path)
    if fps is not None:
        seq = dataclasses.replace(seq, fps=fps)  # re-checked on construction
    stem = seq_path.stem
    if fmt in ("obj", "ply"):
        out_dir = Path(out) if out is not None else seq_path.with_name(f"{stem}_{fmt}")
        return (export_obj if fmt == "obj" else export_ply)(seq, out_dir, with_body=with_body)
    if out is None:
        target = seq_path.with_name(f"{stem}.{fmt}")
    else:
        target = Path(out)
        if target.is_dir():
            target = target / f"{stem}.{fmt}"
        elif target.suffix.lower() not in _SUFFIXES.get(fmt, (f".{fmt}",)):
            endings = " or ".join(_SUFFIXES.get(fmt, (f".{fmt}",)))
            raise SkinfreeError(f"output {target} does not end in {endings} (the format asked for)")
    if fmt == "glb":
        return [export_glb(seq, target, with_body=with_body)]
    if fmt == "usd":
        return [export_usd(seq, target, with_body=with_body)]
    if fmt == "abc":
        return [export_abc(seq, target, with_body=with_body)]

    return [render_comparison_video(seq, target, views=views, progress=progress)]
