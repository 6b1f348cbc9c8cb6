"""Sequence files, per-frame OBJ/PLY, animated GLB, USD and Alembic caches, comparison videos and the display
z-buffer."""

from __future__ import annotations

import importlib.util
import json
import struct
import sys

import numpy as np
import pytest
import trimesh

from skinfree.errors import SkinfreeError
from skinfree.cli import main
from skinfree.viz.export import BLENDER_PYTHON_ENV, export_abc, export_glb, export_obj, export_ply, export_sequence, export_usd
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.video import render_comparison_frames, render_comparison_video
from skinfree.viz.zbuffer import OrthoView, rasterize

T = 6
real_find_spec = importlib.util.find_spec


def _wobble(t: int = T, with_gt: bool = True, with_body: bool = True, seed: int = 0) -> GarmentSequence:
    """An icosphere 'garment' (162 vertices) wobbling over t frames, a noisy prediction of it, a 'body'."""
    rng = np.random.default_rng(seed)
    ico = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v0 = ico.vertices.astype(np.float32)
    k = np.arange(t, dtype=np.float32)[:, None, None]
    gt = v0[None] * (1 + 0.1 * np.sin(k + 3 * v0[None, :, 2:3])) + np.array([0, 0, 1.0], np.float32)
    pred = gt + rng.normal(0, 0.005, gt.shape).astype(np.float32)
    body = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    bv = np.repeat(body.vertices[None].astype(np.float32), t, 0) + np.array([0, 0, 1.0], np.float32)
    bv[:, :, 0] += 0.01 * np.arange(t)[:, None]
    return GarmentSequence(
        vertices=pred, faces=ico.faces, fps=10.0, gt_vertices=gt if with_gt else None,
        body_vertices=bv if with_body else None, body_faces=body.faces if with_body else None, name="wobble",
    )


def _read_glb(path):
    data = path.read_bytes()
    magic, version, total = struct.unpack_from("<4sII", data, 0)
    assert magic == b"glTF" and version == 2 and total == len(data)
    jlen, jtype = struct.unpack_from("<I4s", data, 12)
    assert jtype == b"JSON"
    gltf = json.loads(data[20 : 20 + jlen])
    blen, btype = struct.unpack_from("<I4s", data, 20 + jlen)
    assert btype == b"BIN\0"
    return gltf, data[28 + jlen : 28 + jlen + blen]


def _accessor(gltf, binary, i):
    acc = gltf["accessors"][i]
    view = gltf["bufferViews"][acc["bufferView"]]
    width = {"SCALAR": 1, "VEC3": 3}[acc["type"]]
    dtype = {5126: np.float32, 5125: np.uint32}[acc["componentType"]]
    a = np.frombuffer(binary, dtype, acc["count"] * width, view["byteOffset"] + acc.get("byteOffset", 0))
    return a.reshape(acc["count"], width) if width > 1 else a


# -- sequence files ----------------------------------------------------------------------------------------
def test_sequence_roundtrip(tmp_path):
    seq = _wobble()
    p = seq.save(tmp_path / "s.npz")
    back = GarmentSequence.load(p)
    for k in ("vertices", "faces", "gt_vertices", "body_vertices", "body_faces"):
        np.testing.assert_array_equal(getattr(back, k), getattr(seq, k))
    assert back.fps == 10.0 and back.name == "wobble" and back.num_frames == T
    err = back.errors_mm()
    assert err.shape == (T, 162)
    np.testing.assert_allclose(err, np.linalg.norm(seq.vertices - seq.gt_vertices, axis=-1) * 1000, rtol=1e-5)
    bare = GarmentSequence.load(_wobble(with_gt=False, with_body=False).save(tmp_path / "b.npz"))
    assert not bare.has_gt and not bare.has_body
    with pytest.raises(SkinfreeError, match="no ground truth"):
        bare.errors_mm()


def test_sequence_bad_input(tmp_path):
    good = _wobble()
    with pytest.raises(SkinfreeError, match="shape"):
        GarmentSequence(good.vertices[:, :, :2], good.faces, 10)
    with pytest.raises(SkinfreeError, match="shape"):
        GarmentSequence(good.vertices[0], good.faces, 10)
    bad = good.vertices.copy()
    bad[3, 7, 1] = np.nan
    with pytest.raises(SkinfreeError, match=r"non-finite.*\[3\]"):
        GarmentSequence(bad, good.faces, 10)
    with pytest.raises(SkinfreeError, match="outside"):
        GarmentSequence(good.vertices, good.faces + 1000, 10)
    with pytest.raises(SkinfreeError, match="frames"):
        GarmentSequence(good.vertices, good.faces, 10, gt_vertices=good.gt_vertices[:-1])
    with pytest.raises(SkinfreeError, match="vertices"):
        GarmentSequence(good.vertices, good.faces, 10, gt_vertices=good.gt_vertices[:, :-1])
    with pytest.raises(SkinfreeError, match="together"):
        GarmentSequence(good.vertices, good.faces, 10, body_vertices=good.body_vertices)
    with pytest.raises(SkinfreeError, match="fps"):
        GarmentSequence(good.vertices, good.faces, 0)
    with pytest.raises(SkinfreeError, match="does not exist"):
        GarmentSequence.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(SkinfreeError, match="corrupt"):
        GarmentSequence.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "other.npz", vertices=good.vertices)
    with pytest.raises(SkinfreeError, match="not a skinfree sequence"):
        GarmentSequence.load(tmp_path / "other.npz")
    # a sequence file edited into inconsistency: the file name leads the message
    np.savez(tmp_path / "broken.npz", format="skinfree-sequence", version=1, vertices=bad, faces=good.faces, fps=10.0)
    with pytest.raises(SkinfreeError, match="broken.npz: vertices has non-finite"):
        GarmentSequence.load(tmp_path / "broken.npz")


# -- OBJ / PLY -----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fmt", ["obj", "ply"])
def test_per_frame_meshes(tmp_path, fmt):
    seq = _wobble()
    paths = (export_obj if fmt == "obj" else export_ply)(seq, tmp_path / fmt, with_body=True)
    garment = [p for p in paths if p.name.startswith("garment_")]
    body = [p for p in paths if p.name.startswith("body_")]
    assert len(garment) == T and len(body) == T and all(p.suffix == f".{fmt}" for p in paths)
    assert sorted(p.name for p in (tmp_path / fmt).iterdir()) == sorted(p.name for p in paths)  # no temp files
    for i in (0, T - 1):
        m = trimesh.load(garment[i], process=False)
        assert m.vertices.shape == (162, 3)
        np.testing.assert_allclose(m.vertices, seq.vertices[i], atol=1e-6)
        np.testing.assert_array_equal(m.faces, seq.faces)
        mb = trimesh.load(body[i], process=False)
        np.testing.assert_allclose(mb.vertices, seq.body_vertices[i], atol=1e-6)
    with pytest.raises(SkinfreeError, match="no body"):
        export_obj(_wobble(with_body=False), tmp_path / "x", with_body=True)


# -- GLB -------------------------------------------------------------------------------------------------------
def test_glb_roundtrip_through_trimesh(tmp_path):
    seq = _wobble(t=7)
    path = export_glb(seq, tmp_path / "s.glb")
    scene = trimesh.load(path)
    assert isinstance(scene, trimesh.Scene)
    assert len(scene.geometry) == 7
    names = sorted(scene.geometry)
    assert names == [f"garment_{i:04d}" for i in range(7)]
    for name in names:
        assert scene.geometry[name].vertices.shape == (162, 3)
    for i in (0, 6):
        g = scene.geometry[names[i]]
        np.testing.assert_allclose(g.vertices, seq.vertices[i], atol=1e-5)
        np.testing.assert_array_equal(g.faces, seq.faces)
    assert scene.metadata.get("num_frames") == 7 and scene.metadata.get("fps") == 10.0
    # with the body: one more mesh per frame
    scene = trimesh.load(export_glb(seq, tmp_path / "b.glb", with_body=True))
    assert len(scene.geometry) == 14
    np.testing.assert_allclose(scene.geometry["body_0006"].vertices, seq.body_vertices[6], atol=1e-5)


def test_glb_animation_shows_one_frame_at_a_time(tmp_path):
    t = 5
    seq = _wobble(t=t)
    gltf, binary = _read_glb(export_glb(seq, tmp_path / "s.glb"))
    (anim,) = gltf["animations"]
    assert len(anim["channels"]) == t
    node_frame = {gltf["nodes"][c["target"]["node"]]["name"]: c for c in anim["channels"]}
    assert sorted(node_frame) == [f"garment_{i:04d}" for i in range(t)]

    def scale_at(channel, time):  # STEP interpolation, clamped
        s = anim["samplers"][channel["sampler"]]
        assert s["interpolation"] == "STEP" and channel["target"]["path"] == "scale"
        times, vals = _accessor(gltf, binary, s["input"]), _accessor(gltf, binary, s["output"])
        assert np.all(np.diff(times) > 0)
        k = max(int(np.searchsorted(times, time, side="right")) - 1, 0)
        return vals[k]

    duration = max(float(gltf["accessors"][s["input"]]["max"][0]) for s in anim["samplers"])
    assert duration == pytest.approx(t / seq.fps)
    for frame in range(t):
        for time in ((frame + 0.01) / seq.fps, (frame + 0.99) / seq.fps):
            shown = [n for n, c in node_frame.items() if scale_at(c, time).max() > 0]
            assert shown == [f"garment_{frame:04d}"]
            assert all(np.all(scale_at(c, time) == 0) for n, c in node_frame.items() if n not in shown)
    # a viewer that ignores animations sees frame 0 only
    static = [n["name"] for n in gltf["nodes"] if "mesh" in n and max(n.get("scale", [1, 1, 1])) > 0]
    assert static == ["garment_0000"]


# -- USD / Alembic caches ---------------------------------------------------------------------------------------
def test_usd_roundtrip_through_pxr(tmp_path):
    pytest.importorskip("pxr")
    from pxr import Usd, UsdGeom

    seq = _wobble(t=7)
    for name, head in (("s.usd", b"PXR-USDC"), ("s.usda", b"#usda 1.0")):
        path = export_usd(seq, tmp_path / name, with_body=True)
        assert path.read_bytes().startswith(head)  # the file's ending picks the encoding
        stage = Usd.Stage.Open(str(path))
        assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
        assert stage.GetTimeCodesPerSecond() == stage.GetFramesPerSecond() == 10.0
        assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (0.0, 6.0)
        assert stage.GetDefaultPrim().GetPath() == "/sequence"
        for part, verts, faces in (("garment", seq.vertices, seq.faces), ("body", seq.body_vertices, seq.body_faces)):
            mesh = UsdGeom.Mesh(stage.GetPrimAtPath(f"/sequence/{part}"))
            points = mesh.GetPointsAttr()
            assert points.GetTimeSamples() == [float(i) for i in range(7)]  # frame count
            mid = np.asarray(points.Get(Usd.TimeCode(3)))
            assert mid.shape == verts.shape[1:]  # vertex count
            np.testing.assert_array_equal(mid[17], verts[3, 17])  # one vertex at a middle frame, float32 exact
            np.testing.assert_array_equal(mid, verts[3])
            np.testing.assert_array_equal(np.asarray(mesh.GetFaceVertexIndicesAttr().Get()).reshape(-1, 3), faces)
            assert set(mesh.GetFaceVertexCountsAttr().Get()) == {3}
            lo, hi = np.asarray(mesh.GetExtentAttr().Get(Usd.TimeCode(3)))
            np.testing.assert_allclose([lo, hi], [verts[3].min(0), verts[3].max(0)])
    assert not Usd.Stage.Open(str(export_usd(seq, tmp_path / "g.usd"))).GetPrimAtPath("/sequence/body")
    with pytest.raises(SkinfreeError, match="no body"):
        export_usd(_wobble(with_body=False), tmp_path / "x.usd", with_body=True)


@pytest.mark.slow  # starts Blender
def test_abc_roundtrip_through_blender(tmp_path, monkeypatch):
    from blender_testutil import blender_check, blender_python

    python = blender_python(monkeypatch)
    seq = _wobble(t=7)
    path = export_abc(seq, tmp_path / "s.abc")
    assert path.read_bytes()[:5] == b"Ogawa"  # Alembic's current container
    assert [p.name for p in tmp_path.iterdir()] == ["s.abc"]  # no temporaries left beside it
    (report,) = blender_check(python, [("abc", path, ["garment", "body"])], seq.fps, 3, tmp_path)
    garment = report["garment"]
    assert report["range"] == [0, 6] and garment["objects"] == 1
    assert garment["frames"] == 7 and garment["vertices"] == 162
    np.testing.assert_allclose(garment["at_frame"][17], seq.vertices[3, 17], atol=1e-6)
    np.testing.assert_allclose(garment["at_frame"], seq.vertices[3], atol=1e-6)
    assert report["body"]["objects"] == 0  # not asked for


def test_cache_without_its_extra(tmp_path, monkeypatch, capsys):
    """A format whose extra is missing: one error line naming the pip install that adds it, exit 2."""
    src = _wobble().save(tmp_path / "s.npz")
    monkeypatch.setitem(sys.modules, "pxr", None)  # import pxr raises ImportError, as without usd-core
    with pytest.raises(SkinfreeError, match=r"usd-core.*pip install 'skinfree\[usd\]'"):
        export_sequence(src, "usd")
    monkeypatch.delenv(BLENDER_PYTHON_ENV, raising=False)
    monkeypatch.setattr(importlib.util, "find_spec", lambda name, *a: None if name == "bpy" else real_find_spec(name, *a))
    with pytest.raises(SkinfreeError, match=r"bpy.*pip install 'skinfree\[abc\]'"):
        export_sequence(src, "abc")
    for fmt, extra in (("usd", "usd"), ("abc", "abc")):
        assert main(["export", str(src), "--format", fmt, "--quiet"]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and err.startswith("error: ") and f"pip install 'skinfree[{extra}]'" in err
        assert "Traceback" not in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.npz"]  # nothing half-written
    monkeypatch.setenv(BLENDER_PYTHON_ENV, str(tmp_path / "no-python"))
    with pytest.raises(SkinfreeError, match=f"{BLENDER_PYTHON_ENV}=.*not an executable"):
        export_sequence(src, "abc")


# -- videos ----------------------------------------------------------------------------------------------------
def test_gif_and_mp4_frame_counts(tmp_path):
    import imageio.v2 as imageio
    from PIL import Image

    seq = _wobble()
    gif = render_comparison_video(seq, tmp_path / "c.gif", size=(96, 128))
    with Image.open(gif) as im:
        assert im.n_frames == T
    frames = imageio.mimread(gif)
    assert len(frames) == T and frames[0].shape[0] % 16 == 0 and frames[0].shape[1] % 16 == 0
    mp4 = render_comparison_video(seq, tmp_path / "c.mp4", size=(96, 128))
    reader = imageio.get_reader(mp4)
    try:
        assert reader.count_frames() == T
        assert reader.get_meta_data()["fps"] == pytest.approx(10.0)
    finally:
        reader.close()
    with pytest.raises(SkinfreeError, match=r"\.mp4 or \.gif"):
        render_comparison_video(seq, tmp_path / "c.avi")
    with pytest.raises(SkinfreeError, match="view"):
        render_comparison_video(seq, tmp_path / "d.gif", views=("top",))


def test_comparison_panels():
    seq = _wobble()
    f = next(render_comparison_frames(seq, size=(96, 128)))
    h, w = f.shape[:2]
    assert w >= 3 * 96 and w % 16 == 0 and h % 16 == 0
    panels = [f[22 : 22 + 128, i * 96 : (i + 1) * 96].astype(int) for i in range(3)]
    assert np.abs(panels[0] - panels[1]).sum() > 0  # prediction differs from ground truth
    exact = GarmentSequence(seq.gt_vertices, seq.faces, seq.fps, gt_vertices=seq.gt_vertices,
                            body_vertices=seq.body_vertices, body_faces=seq.body_faces)
    f = next(render_comparison_frames(exact, size=(96, 128)))
    panels = [f[22 : 22 + 128, i * 96 : (i + 1) * 96].astype(int) for i in range(3)]
    np.testing.assert_array_equal(panels[0], panels[1])
    # no ground truth: the prediction alone, two views as two rows
    single = list(render_comparison_frames(_wobble(with_gt=False), views=("front", "side"), size=(96, 128)))
    assert len(single) == T
    assert single[0].shape[1] == 96 and single[0].shape[0] >= 2 * 128
    # ground truth without a body: three panels of the garment alone
    f = next(render_comparison_frames(_wobble(with_body=False), size=(96, 128)))
    assert f.shape[1] >= 3 * 96 and (f[22 : 22 + 128, :96] < 250).any()


# -- display z-buffer -------------------------------------------------------------------------------------------
def test_rasterize_coverage_and_depth():
    # a 10x10-pixel square at depth 1 in front of a 20x20 one at depth 2
    quad = np.array([[0, 1, 2], [0, 2, 3]])
    near = np.array([[5, 5], [15, 5], [15, 15], [5, 15]], np.float32)
    far = np.array([[0, 0], [20, 0], [20, 20], [0, 20]], np.float32)
    xy = np.concatenate([far, near])
    depth = np.array([2, 2, 2, 2, 1, 1, 1, 1], np.float32)
    faces = np.concatenate([quad, quad + 4])
    face, bary, z = rasterize(xy, depth, faces, 24, 24)
    assert (face >= 0).sum() == 400
    assert set(np.unique(face[5:15, 5:15])) <= {2, 3} and (face[5:15, 5:15] >= 2).all()
    assert (face[:20, :20][~np.pad(np.ones((10, 10), bool), 5)] < 2).all()
    np.testing.assert_allclose(bary.sum(-1)[face >= 0], 1, atol=1e-5)
    np.testing.assert_allclose(z[5:15, 5:15], 1, atol=1e-5)
    assert np.isinf(z[face < 0]).all()
    # reversed draw order gives the same picture
    face2, _, _ = rasterize(np.concatenate([near, far]), depth[::-1].copy(), np.concatenate([quad, quad + 4]), 24, 24)
    np.testing.assert_array_equal(face2 >= 0, face >= 0)
    assert (face2[5:15, 5:15] < 2).all()


def test_ortho_view_culls_only_back_faces():
    ico = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    lo, hi = OrthoView.bounds("front", [ico.vertices])
    cam = OrthoView("front", lo, hi, 64, 64)
    full = cam.raster(ico.vertices, ico.faces)
    culled = cam.raster(ico.vertices, ico.faces, cull_back=True)
    flipped = cam.raster(ico.vertices, ico.faces[:, ::-1], cull_back=True)  # inward winding
    for r in (culled, flipped):
        np.testing.assert_array_equal(np.isfinite(r.depth), np.isfinite(full.depth))
        np.testing.assert_allclose(r.depth, full.depth, atol=1e-6)  # the front surface is what remains
    assert len(culled.faces) < 0.6 * len(ico.faces)


# -- CLI entry ---------------------------------------------------------------------------------------------------
def test_export_sequence(tmp_path):
    src = _wobble().save(tmp_path / "run" / "pred.npz")
    objs = export_sequence(src, "obj", progress=False)
    assert len(objs) == T and objs[0].parent == tmp_path / "run" / "pred_obj"
    (glb,) = export_sequence(src, "GLB", progress=False)
    assert glb == tmp_path / "run" / "pred.glb" and len(trimesh.load(glb).geometry) == T
    (gif,) = export_sequence(src, "gif", tmp_path, progress=False)
    assert gif == tmp_path / "pred.gif" and gif.exists()
    with pytest.raises(SkinfreeError, match="unknown export format"):
        export_sequence(src, "fbx")
    with pytest.raises(SkinfreeError, match=r"does not end in \.glb"):
        export_sequence(src, "glb", tmp_path / "x.mp4")
    with pytest.raises(SkinfreeError, match=r"does not end in \.usd or \.usdc or \.usda"):
        export_sequence(src, "usd", tmp_path / "x.abc")
    if importlib.util.find_spec("pxr") is not None:
        (usd,) = export_sequence(src, "usd", progress=False)
        assert usd == tmp_path / "run" / "pred.usd" and usd.exists()
        (usda,) = export_sequence(src, "usd", tmp_path / "y.usda", fps=24)
        assert b"timeCodesPerSecond = 24" in usda.read_bytes()
    with pytest.raises(SkinfreeError, match="does not exist"):
        export_sequence(tmp_path / "nope.npz", "glb")
    with pytest.raises(SkinfreeError, match="fps"):
        export_sequence(src, "glb", tmp_path / "y.glb", fps=-1)
    (fast,) = export_sequence(src, "glb", tmp_path / "fast.glb", fps=25)
    assert trimesh.load(fast).metadata["fps"] == 25.0


# -- a real simulated clip ---------------------------------------------------------------------------------------
def test_from_clip(tiny_dataset, tmp_path):
    cid = tiny_dataset.clip_ids()[0]
    clip = tiny_dataset.load_clip(cid)
    seq = GarmentSequence.from_clip(tiny_dataset, cid)
    assert seq.name == cid and seq.num_frames == clip.num_frames and not seq.has_gt
    np.testing.assert_array_equal(seq.vertices, clip.garment_vertices)
    np.testing.assert_array_equal(seq.faces, tiny_dataset.template(clip.template).faces)
    assert seq.body_vertices.shape == (clip.num_frames, 13718, 3) and seq.body_faces.shape == (27420, 3)
    scene = trimesh.load(export_glb(seq, tmp_path / "clip.glb"))
    assert len(scene.geometry) == clip.num_frames
    last = scene.geometry[f"garment_{clip.num_frames - 1:04d}"]
    np.testing.assert_allclose(last.vertices, clip.garment_vertices[-1], atol=1e-5)
