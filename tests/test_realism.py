"""Realism figures: pure functions on synthetic data, then the real tiny dataset, manifest and `data info`."""

import json
import shutil

import numpy as np
import pytest
import torch

from skinfree.data.dataset import GarmentDataset
from skinfree.data.realism import (
    REGIONS,
    bone_region,
    compute_realism,
    rest_ease,
    skin_template,
    skinning_residual,
    update_realism,
    vertex_regions,
    wrinkle_angle,
)
from skinfree.errors import SkinfreeError


def _rigid(rng, n):
    """(n, 4, 4) random rotations with random translations."""
    q, _ = np.linalg.qr(rng.normal(size=(n, 3, 3)))
    q *= np.sign(np.linalg.det(q))[:, None, None]  # proper rotations
    m = np.tile(np.eye(4), (n, 1, 1))
    m[:, :3, :3] = q
    m[:, :3, 3] = rng.normal(size=(n, 3))
    return m


def _grid(n=30, h=0.01):
    """A flat n x n sheet in z = 0, spacing h metres: (n*n, 3) vertices, (F, 3) faces."""
    x, y = np.meshgrid(np.arange(n) * h, np.arange(n) * h, indexing="ij")
    v = np.stack([x.ravel(), y.ravel(), np.zeros(n * n)], 1)
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel(), i[:-1, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


# -- skinning residual ----------------------------------------------------------------------------------------
def test_skinning_uses_posed_times_inverse_rest():
    # one bone sitting at (1, 0, 0), rotated 90 degrees about z in place: its origin stays, (2,0,0) -> (1,1,0)
    rest = np.eye(4)[None].copy()
    rest[0, :3, 3] = [1, 0, 0]
    posed = rest.copy()[None]
    posed[0, 0, :3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]
    tv = np.array([[1.0, 0, 0], [2.0, 0, 0]])
    out = skin_template(tv, tv, np.ones((2, 1)), rest, posed)
    np.testing.assert_allclose(out[0], [[1, 0, 0], [1, 1, 0]], atol=1e-6)


def test_skinning_residual_zero_for_skinned_and_offset_for_shifted_truth():
    rng = np.random.default_rng(0)
    j, v, n, t = 5, 200, 300, 4
    body_rest = rng.normal(size=(v, 3))
    w = rng.random((v, j)) ** 4
    w /= w.sum(1, keepdims=True)
    rest, posed = _rigid(rng, j), _rigid(rng, t * j).reshape(t, j, 4, 4)
    tv = body_rest[rng.integers(0, v, n)] + 0.001 * rng.normal(size=(n, 3))
    skinned = skin_template(tv, body_rest, w, rest, posed)
    assert skinning_residual(skinned, skinned).max() == 0
    d = rng.normal(size=(t, n, 3))
    d *= 0.010 / np.linalg.norm(d, axis=-1, keepdims=True)
    np.testing.assert_allclose(skinning_residual(skinned, skinned + d), 0.010, atol=1e-5)
    # an unskinned (rest-pose) truth is far from the skinned template
    assert skinning_residual(skinned, np.repeat(tv[None], t, 0)).mean() > 0.1
    with pytest.raises(SkinfreeError):
        skinning_residual(skinned, skinned[:, :-1])


def test_anny_body_is_linear_blend_skinning(body):
    # skinning the zero-pose body with its own weights rebuilds anny's posed body: our LBS convention is anny's
    # (anny's zero pose differs from its internal rest by a few mm at neck and fingers, hence the tolerance)
    from skinfree.motion import generate_motion

    j = len(body.bone_names)
    m = generate_motion("walk", body.bone_names, num_frames=6, fps=30.0, seed=3, name="walk_03")
    shape = body.default_shape()
    ro = body.forward(torch.zeros(1, j, 3), None, shape)
    po = body.forward(torch.from_numpy(m.poses), torch.from_numpy(m.root_translation), shape)
    rv = ro.vertices[0].numpy()
    skinned = skin_template(rv, rv, body.skinning_weights.numpy(), ro.bone_transforms[0].numpy(),
                            po.bone_transforms.numpy())
    res = skinning_residual(skinned, po.vertices.numpy())
    assert res.mean() < 5e-5 and res.max() < 2e-3, (res.mean(), res.max())
    # and a wrong convention (no inverse rest transform) is far off
    bad = skin_template(rv, rv, body.skinning_weights.numpy(), np.eye(4)[None].repeat(j, 0),
                        po.bone_transforms.numpy())
    assert np.linalg.norm(bad - po.vertices.numpy(), axis=-1).mean() > 0.05


# -- wrinkles -------------------------------------------------------------------------------------------------
def test_wrinkle_angle_flat_sheet_is_zero_and_ripples_are_not():
    v, f = _grid()
    flat = np.stack([v, v @ _rigid(np.random.default_rng(2), 1)[0, :3, :3].T])  # two frames, one rotated
    assert wrinkle_angle(flat, f) < 1e-6
    rippled = v.copy()
    rippled[:, 2] = 0.004 * np.sin(2 * np.pi * v[:, 0] / 0.06)  # 6 cm wavelength, 4 mm amplitude
    big = v.copy()
    big[:, 2] = 0.004 * np.sin(2 * np.pi * v[:, 0] / 0.6)  # same amplitude, 10x the wavelength: no wrinkle
    a_ripple, a_big = wrinkle_angle(rippled[None], f), wrinkle_angle(big[None], f)
    assert a_ripple > 5.0, a_ripple
    assert a_big < 0.2 * a_ripple, (a_big, a_ripple)
    assert 0 < a_ripple < 90


# -- ease -----------------------------------------------------------------------------------------------------
def test_rest_ease_of_a_shell_20mm_off_a_sphere():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=4, radius=0.3)
    out = rest_ease(s.vertices * (0.32 / 0.3), s.vertices, s.faces)
    np.testing.assert_allclose(out, 0.020, atol=5e-4)
    inside = rest_ease(s.vertices * (0.28 / 0.3), s.vertices, s.faces)
    np.testing.assert_allclose(inside, -0.020, atol=5e-4)  # signed: a garment inside the body has negative ease


def test_every_anny_bone_has_a_region(body):
    regions = {b: bone_region(b) for b in body.bone_names}
    assert "other" not in regions.values(), [b for b, r in regions.items() if r == "other"]
    assert regions["upperarm01.L"] == "arms" and regions["toe1-1.R"] == "legs"
    assert regions["spine03"] == "torso" and regions["head"] == "head" and regions["neck01"] == "head"
    vr = vertex_regions(body.skinning_weights, body.bone_names)
    assert vr.shape == (body.num_vertices,)
    assert {REGIONS[r] for r in np.unique(vr)} == {"torso", "arms", "legs", "head"}


# -- the real tiny dataset ------------------------------------------------------------------------------------
def _copy(tiny_dataset_dir, tmp_path, drop_realism=True):
    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset_dir, root)
    m = json.loads((root / "manifest.json").read_text())
    if drop_realism:
        m.pop("realism", None)
        (root / "manifest.json").write_text(json.dumps(m, indent=2, sort_keys=True) + "\n")
    return root, m


def test_tiny_dataset_realism_figures(tiny_dataset):
    r = compute_realism(tiny_dataset, "tshirt", max_frames_per_clip=8)
    tpl = tiny_dataset.template("tshirt")
    assert r["vertices"] == tpl.num_vertices and r["clips"] == 2 and r["frames"] == 16
    assert 0 < r["ease_median_mm"] <= r["ease_p90_mm"] < 200
    assert {"torso", "arms"} <= set(r["ease_by_region"])
    for reg in r["ease_by_region"].values():
        assert reg["median_mm"] <= reg["p90_mm"]
    assert 0 < r["skinning_residual_mean_mm"] <= r["skinning_residual_p95_mm"] < 500
    assert 0 < r["wrinkle_angle_deg"] < 90
    assert 0 <= r["inside_pct"] <= r["inside_max_pct"] <= 100
    assert r["sim_seconds_per_frame"] > 0
    json.dumps(r)  # plain JSON types only
    assert all(type(v) in (int, float, dict) for v in r.values())
    with pytest.raises(SkinfreeError, match="no garment template"):
        compute_realism(tiny_dataset, "cape")


def test_update_realism_writes_manifest_and_keeps_the_rest(tiny_dataset_dir, tmp_path):
    root, before = _copy(tiny_dataset_dir, tmp_path)
    out = update_realism(root, max_frames_per_clip=4)
    after = json.loads((root / "manifest.json").read_text())
    assert set(out) == {"tshirt"} and after["realism"] == out
    assert after["realism"]["tshirt"]["skinning_residual_mean_mm"] > 0
    assert {k: v for k, v in after.items() if k != "realism"} == before
    # nothing stale: no recomputation, no write
    mtime = (root / "manifest.json").stat().st_mtime_ns
    assert update_realism(root, stale_only=True) == out
    assert (root / "manifest.json").stat().st_mtime_ns == mtime


def test_update_realism_skips_garments_without_clips(tiny_dataset_dir, tmp_path):
    root, before = _copy(tiny_dataset_dir, tmp_path)
    for p in (root / "clips").glob("*.npz"):
        p.unlink()
    assert update_realism(root) == {}
    assert json.loads((root / "manifest.json").read_text()) == before


def test_data_info_prints_and_stores_realism(tiny_dataset_dir, tmp_path, capsys):
    from skinfree.cli import main
    from skinfree.data.info import format_dataset_summary, summarize

    root, _ = _copy(tiny_dataset_dir, tmp_path)
    s = summarize(root)  # computed on the fly, and stored
    assert s["realism"]["tshirt"]["clips"] == 2
    assert "realism" in json.loads((root / "manifest.json").read_text())
    text = format_dataset_summary(s)
    assert "realism" in text and "skin res" in text and "torso" in text
    assert main(["data", "info", str(root), "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["realism"] == s["realism"]
    assert GarmentDataset(root).manifest["realism"] == s["realism"]


def test_clips_without_sim_time_or_inside_figures(tiny_dataset_dir, tmp_path):
    from skinfree.data.info import format_realism
    from skinfree.io import atomic_save_npz, load_npz

    root, _ = _copy(tiny_dataset_dir, tmp_path)
    for p in (root / "clips").glob("*.npz"):  # as hand-made datasets are written
        z = load_npz(p)
        atomic_save_npz(p, **{k: v for k, v in z.items() if k not in ("sim_seconds", "q_inside_fraction")})
    r = compute_realism(GarmentDataset(root), "tshirt", max_frames_per_clip=2)
    assert r["sim_seconds_per_frame"] is None and r["inside_pct"] is None and r["frames"] == 4
    assert r["skinning_residual_mean_mm"] > 0
    assert "-/-" in "\n".join(format_realism({"tshirt": r}))
    with pytest.raises(SkinfreeError, match="at least 1"):
        compute_realism(GarmentDataset(root), "tshirt", max_frames_per_clip=0)
