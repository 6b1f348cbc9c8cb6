"""The image dataset on a small dataset folder: caches, decoding back to 3D, normalisation, bad clips."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch

from render_testutil import make_dataset
from skinfree.body import get_body
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.geometry import to_body_frame, vertex_normals
from skinfree.render import FrameImageDataset, decode_normals
from skinfree.render.image_dataset import IMAGE_KEYS

RES = 48


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    return make_dataset(tmp_path_factory.mktemp("render") / "ds", frames=3)


@pytest.fixture(scope="module")
def train(root):
    return FrameImageDataset(root, "train", image_size=RES)


def _bary_combine(raster, values: np.ndarray, view: int) -> tuple[np.ndarray, np.ndarray]:
    """Independent per-pixel interpolation: (covered flat pixels, (P, C) values)."""
    p2f = raster.pix_to_face[view].reshape(-1).numpy()
    cov = np.nonzero(p2f >= 0)[0]
    bary = raster.bary[view].reshape(-1, 3).numpy()[cov].astype(np.float64)
    corners = raster.faces.numpy()[p2f[cov]]
    return cov, (bary[:, :, None] * values[corners]).sum(1)


def test_items_shapes_ranges_and_cache_files(root, train):
    assert len(train) == 2 * 3
    item = train[4]
    for k in IMAGE_KEYS:
        assert item[k].shape == (2, 3, RES, RES) and item[k].dtype == torch.float32, k
    assert item["mask"].shape == (2, 1, RES, RES) and item["body_mask"].shape == (2, 1, RES, RES)
    assert item["clip_id"] == train.index[4][0] and item["frame"] == 1 and item["template"] == "shirt"
    for k in IMAGE_KEYS:
        m = item["body_mask"] if k.startswith("body") else item["mask"]
        fg = item[k][m.expand(-1, 3, -1, -1) > 0]
        assert (item[k][m.expand(-1, 3, -1, -1) == 0] == 0).all(), f"{k} nonzero off the silhouette"
        assert fg.min() >= 0 and fg.max() <= 1, f"{k} outside [0, 1] on the train split"
        assert fg.std() > 0.02, f"{k} is flat"
    assert item["mask"].sum() > 0.1 * RES * RES and item["body_mask"].sum() > item["mask"].sum() * 0.8
    rc = root / "render_cache"
    assert (rc / f"shirt_{RES}.npz").exists() and (rc / "encoding.json").exists()
    assert len(list(rc.glob(f"shirt_{RES}_body_*.npz"))) == 2  # two body shapes in the train split
    assert len(list((rc / "clips").glob("*.npy"))) == 2
    # the template images do not depend on the frame
    assert torch.equal(train[0]["template_pos"], train[5]["template_pos"])


def test_target_and_body_images_decode_to_normalised_meshes(root, train):
    ds = GarmentDataset(root)
    cid, k = train.index[4]
    clip = ds.load_clip(cid)
    body = get_body()
    out = body.forward(torch.from_numpy(clip.motion.poses), torch.from_numpy(clip.motion.root_translation),
                       clip.body_shape)
    r = out.root_transform[k].numpy().astype(np.float64)
    # normalise independently: R^T (p - t)
    g = (clip.garment_vertices[k].astype(np.float64) - r[:3, 3]) @ r[:3, :3]
    b = (out.vertices[k].numpy().astype(np.float64) - r[:3, 3]) @ r[:3, :3]
    item = train[4]
    enc = train.encoding()
    for name, raster, verts, faces in (
        ("target", train.raster("shirt"), g, ds.template("shirt").faces),
        ("body", train.body_raster("shirt", clip.body_shape), b, body.faces.numpy()),
    ):
        pos = enc.decode(item[f"{name}_pos"], dim=1).permute(0, 2, 3, 1).reshape(2, -1, 3).numpy()
        nrm = decode_normals(item[f"{name}_nrm"]).permute(0, 2, 3, 1).reshape(2, -1, 3).numpy()
        n = vertex_normals(torch.from_numpy(verts), faces).numpy()
        for s in range(2):
            cov, want = _bary_combine(raster, verts, s)
            assert np.abs(pos[s][cov] - want).max() < 1e-5, name
            cov, want_n = _bary_combine(raster, n, s)
            assert np.abs(nrm[s][cov] - want_n).max() < 1e-5, name


def test_rigid_motion_changes_body_images_only_through_normalisation(root, train):
    from scipy.spatial.transform import Rotation

    ds = GarmentDataset(root)
    clip = ds.load_clip(train.clip_ids[0])
    out = ds.pose_body(clip)
    v, root_t = out.vertices, out.root_transform
    t = v.shape[0]
    gm = torch.eye(4).repeat(t, 1, 1)
    gm[:, :3, :3] = torch.from_numpy(Rotation.random(t, random_state=3).as_matrix()).float()
    gm[:, :3, 3] = torch.tensor([[1.5, -2.0, 0.3]]).repeat(t, 1)
    moved = v @ gm[:, :3, :3].transpose(1, 2) + gm[:, None, :3, 3]
    base = train.render_body_images(v, root_t, "shirt", clip.body_shape)
    assert base["body_pos"].shape == (t, 2, 3, RES, RES)
    # body and its root move together: identical images
    same = train.render_body_images(moved, gm @ root_t, "shirt", clip.body_shape)
    for k in ("body_pos", "body_nrm"):
        assert torch.allclose(same[k], base[k], atol=2e-5), k
    # the body moves but the root does not: images show exactly the moved body in the old root's frame
    diff = train.render_body_images(moved, root_t, "shirt", clip.body_shape)
    assert (diff["body_pos"] - base["body_pos"]).abs().max() > 0.05
    enc = train.encoding()
    raster = train.body_raster("shirt", clip.body_shape)
    expect = to_body_frame(moved.double(), root_t.double()).numpy()
    for f in range(t):
        pos = enc.decode(diff["body_pos"][f], dim=1).permute(0, 2, 3, 1).reshape(2, -1, 3).numpy()
        for s in range(2):
            cov, want = _bary_combine(raster, expect[f], s)
            assert np.abs(pos[s][cov] - want).max() < 2e-5
    # the dataset's own body images are the normalised ones
    item = train[0]
    assert item["clip_id"] == clip.clip_id and torch.allclose(item["body_pos"], base["body_pos"][0], atol=1e-6)
    with pytest.raises(SkinfreeError, match="body vertices must be"):
        train.render_body_images(v[:, :-1], root_t, "shirt", clip.body_shape)


def test_cache_is_reused_and_invalidated(root, train, monkeypatch):
    first = train[2]
    calls = []
    orig = GarmentDataset.pose_body
    monkeypatch.setattr(GarmentDataset, "pose_body", lambda self, c: calls.append(c.clip_id) or orig(self, c))
    again = FrameImageDataset(root, "train", image_size=RES)
    assert calls == []  # nothing posed or normalised again: read from render_cache
    for k in IMAGE_KEYS:
        assert torch.equal(again[2][k], first[k])
    test = FrameImageDataset(root, "test", image_size=RES)
    assert calls == [test.clip_ids[0]] and len(test) == 3
    assert np.array_equal(test.encoding().lo, train.encoding().lo)  # one encoding for the dataset
    # a regenerated clip file invalidates its cached attributes
    cid = train.clip_ids[0]
    path = GarmentDataset(root).clip_path(cid)
    z = dict(np.load(path))
    z["garment_vertices"] = z["garment_vertices"] + np.float32(0.001)
    np.savez_compressed(path, **z)
    FrameImageDataset(root, "train", image_size=RES)
    assert cid in calls
    # pickles for DataLoader workers (clip memory maps are reopened, not copied)
    clone = pickle.loads(pickle.dumps(again))
    assert torch.equal(clone[3]["body_pos"], again[3]["body_pos"])
    batch = next(iter(torch.utils.data.DataLoader(again, batch_size=2)))
    assert batch["target_pos"].shape == (2, 2, 3, RES, RES) and len(batch["clip_id"]) == 2


@pytest.mark.parametrize("bad,msg", [("count", "vertices but template 'shirt' has"), ("nan", "non-finite")])
def test_bad_clips_give_one_line_errors(tmp_path, bad, msg):
    root = make_dataset(tmp_path / "ds", frames=2, bad=bad)
    with pytest.raises(SkinfreeError, match=msg) as e:
        FrameImageDataset(root, "train", image_size=16)
    assert "\n" not in str(e.value)


def test_unknown_split_and_empty_selection(root):
    with pytest.raises(SkinfreeError, match="split"):
        FrameImageDataset(root, "validation", image_size=RES)
    with pytest.raises(SkinfreeError, match="no finished clips"):
        FrameImageDataset(root, "train", image_size=RES, templates=["dress"])
    with pytest.raises(SkinfreeError, match="frames 0..2"):
        FrameImageDataset(root, "train", image_size=RES).cache.frame_images(
            GarmentDataset(root).clip_ids("train")[0], 7)


def test_real_tiny_dataset_images_decode_to_the_simulation(tiny_dataset):
    """On the generator's simulated t-shirt clips: target images are the normalised simulated garment."""
    ds = FrameImageDataset(tiny_dataset.root, "train", image_size=64)
    cid, k = ds.index[len(ds) // 2]
    clip = tiny_dataset.load_clip(cid)
    out = tiny_dataset.pose_body(clip)
    g = to_body_frame(torch.from_numpy(clip.garment_vertices[k]).double(), out.root_transform[k].double()).numpy()
    item = ds[len(ds) // 2]
    assert item["clip_id"] == cid and item["frame"] == k
    raster = ds.raster(clip.template)
    pos = ds.encoding().decode(item["target_pos"], dim=1).permute(0, 2, 3, 1).reshape(2, -1, 3).numpy()
    for s in range(2):
        cov, want = _bary_combine(raster, g, s)
        assert np.abs(pos[s][cov] - want).max() < 1e-5
        fg = item["target_pos"][s][:, item["mask"][s, 0] > 0]
        assert fg.min() >= 0 and fg.max() <= 1
    # the simulated garment moves away from the template: target and template images differ
    assert (item["target_pos"] - item["template_pos"]).abs().max() > 0.01
    # and reading the vertices back from the target images recovers the visible ones
    smp = ds.renderer(clip.template).sample(ds.encoding().decode(item["target_pos"][None], dim=2))
    vis = smp.weight > 0.5
    err = np.linalg.norm(smp.values[0].numpy() - g, axis=1)
    assert vis.float().mean() > 0.4 and np.median(err[vis.numpy()]) < 3e-3
