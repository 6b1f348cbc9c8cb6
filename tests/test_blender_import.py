"""The GLB, USD and Alembic exports, imported in real Blender (``bpy``, headless) with its own importers.

What a Blender user sees after File > Import with the scene at the sequence's frame rate: as many frames as
the sequence, its vertex count, and at frame K its frame K's positions in metres, z up (the GLB is y up; its
importer turns it back; the Alembic file is y up too and so turned).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from blender_testutil import blender_check, blender_python

from skinfree.cli import main
from skinfree.viz.sequence import GarmentSequence

T, MID = 9, 4


def _sequence() -> GarmentSequence:
    """A 'garment' (icosphere, 162 vertices) that breathes and a 'body' (42 vertices) that walks, at 12 fps."""
    ico = trimesh.creation.icosphere(subdivisions=2, radius=0.3)
    v0 = ico.vertices.astype(np.float32)
    k = np.arange(T, dtype=np.float32)[:, None, None]
    garment = v0[None] * (1 + 0.1 * np.sin(k + 3 * v0[None, :, 2:3])) + np.array([0.1, 0.2, 1.0], np.float32)
    body = trimesh.creation.icosphere(subdivisions=1, radius=0.2)
    bv = np.repeat(body.vertices[None].astype(np.float32), T, 0) + np.array([0.0, 0.0, 1.0], np.float32)
    bv[:, :, 1] += 0.02 * np.arange(T)[:, None]
    return GarmentSequence(garment, ico.faces, 12.0, body_vertices=bv, body_faces=body.faces, name="breathe")


@pytest.mark.slow  # starts Blender
def test_exports_import_in_blender(tmp_path, monkeypatch):
    python = blender_python(monkeypatch)
    seq = _sequence()
    src = seq.save(tmp_path / "seq.npz")
    files = []
    for fmt in ("glb", "usd", "abc"):
        out = tmp_path / f"seq.{fmt}"
        assert main(["export", str(src), "--format", fmt, "--with-body", "--out", str(out), "--quiet"]) == 0
        files.append((fmt, out, ["garment", "body"]))
    reports = blender_check(python, files, seq.fps, MID, tmp_path)
    for (fmt, _, _), report in zip(files, reports):
        for part, verts in (("garment", seq.vertices), ("body", seq.body_vertices)):
            got = report[part]
            where = f"{fmt} {part}: {got['frames']} frames, {got['vertices']} vertices"
            assert got["frames"] == T and got["vertices"] == verts.shape[1], where
            # one vertex, then all of them, at a middle frame: float32 positions through the axis turns
            np.testing.assert_allclose(got["at_frame"][17], verts[MID, 17], atol=1e-5, err_msg=where)
            np.testing.assert_allclose(got["at_frame"], verts[MID], atol=1e-5, err_msg=where)
    glb, usd, abc = reports
    assert glb["garment"]["objects"] == T  # one mesh per frame, shown in turn
    assert usd["garment"]["objects"] == abc["garment"]["objects"] == 1  # one mesh whose points move
    assert usd["range"] == abc["range"] == [0, T - 1]  # the importers set the scene's range from the file
