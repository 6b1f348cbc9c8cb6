"""Baselines: skinning geometry, the regressors (overfit, save/load, resume) and the entry points."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch

from skinfree.baselines import baseline_names, fit_baseline, get_baseline, load_any, predict_baseline
from skinfree.baselines.common import PreparedClip, train_adam
from skinfree.baselines.lbs import SkinnedGarment
from skinfree.body.skinning import (
    garment_bones,
    inverse_lbs,
    lbs,
    nearest_skinning_weights,
    pose_features,
    skinning_transforms,
)
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.garments.template import GarmentTemplate, template_path
from skinfree.geometry.frames import from_body_frame, to_body_frame
from skinfree.io import atomic_save_npz, atomic_write_json


def _rest(body, shape):
    return body.forward(torch.zeros(1, len(body.bone_names), 3), None, shape)


def _random_pose(body, t: int, amp: float, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(t, len(body.bone_names), 3, generator=g) - 0.5) * 2 * amp


# ------------------------------------------------------------------------------------------- skinning
def test_lbs_at_rest_pose_returns_template(body, tiny_dataset):
    tpl = tiny_dataset.template("tshirt")
    sk = SkinnedGarment(body, tpl)
    zero = _rest(body, tpl.body_shape)
    t = sk.transforms(zero.bone_transforms.expand(3, -1, -1, -1), tpl.body_shape)
    out = sk.pose(torch.from_numpy(tpl.vertices), t)
    assert out.shape == (3, tpl.num_vertices, 3)
    np.testing.assert_allclose(out.numpy(), np.broadcast_to(tpl.vertices, out.shape), atol=1e-6)
    w = sk.weights.numpy()
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-5)
    assert 0 not in sk.bones.tolist()


def test_lbs_follows_rigid_root_motion_exactly(body, tiny_dataset):
    tpl = tiny_dataset.template("tshirt")
    sk = SkinnedGarment(body, tpl)
    t = 4
    poses = torch.zeros(t, len(body.bone_names), 3)
    poses[:, 0] = torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 1.2], [0.4, -0.3, 0.2], [-1.0, 0.5, 2.5]])
    trans = torch.tensor([[0.0, 0.0, 0.0], [0.3, -0.2, 0.1], [1.0, 2.0, -0.5], [-0.7, 0.1, 0.4]])
    bo = body.forward(poses, trans, tpl.body_shape)
    zero = _rest(body, tpl.body_shape)
    g = bo.root_transform @ torch.linalg.inv(zero.root_transform[0])  # the rigid motion of the whole body
    assert torch.allclose(g[:, :3, :3] @ g[:, :3, :3].transpose(1, 2), torch.eye(3).expand(t, 3, 3), atol=1e-5)
    posed = sk.pose(torch.from_numpy(tpl.vertices), sk.transforms(bo.bone_transforms, tpl.body_shape))
    v = torch.from_numpy(tpl.vertices)
    expect = v @ g[:, :3, :3].transpose(1, 2) + g[:, None, :3, 3]
    assert (posed - expect).norm(dim=-1).max() < 1e-5
    # and the body itself moved rigidly too (the premise of the check)
    body_expect = zero.vertices[0] @ g[:, :3, :3].transpose(1, 2) + g[:, None, :3, 3]
    assert (bo.vertices - body_expect).norm(dim=-1).max() < 1e-4


def test_inverse_lbs_inverts_lbs(body, tiny_dataset):
    tpl = tiny_dataset.template("tshirt")
    sk = SkinnedGarment(body, tpl)
    poses = _random_pose(body, 3, 0.4, seed=1)
    bo = body.forward(poses, torch.randn(3, 3, generator=torch.Generator().manual_seed(2)) * 0.2, tpl.body_shape)
    tr = sk.transforms(bo.bone_transforms, tpl.body_shape)
    canon = torch.from_numpy(tpl.vertices) + 0.01 * torch.randn(3, tpl.num_vertices, 3)
    posed = sk.pose(canon, tr)
    assert (posed - canon).norm(dim=-1).max() > 0.05  # the pose actually moves the garment
    back = sk.unpose(posed, tr)
    assert (back - canon).norm(dim=-1).max() < 1e-5
    # and the other way round on a real simulated clip
    clip = tiny_dataset.load_clip(tiny_dataset.clip_ids()[0])
    bo = tiny_dataset.pose_body(clip)
    tr = sk.transforms(bo.bone_transforms, clip.body_shape)
    g = torch.from_numpy(clip.garment_vertices)
    assert (sk.pose(sk.unpose(g, tr), tr) - g).norm(dim=-1).max() < 1e-5


def test_skinning_weights_reproduce_the_body(body):
    """anny is LBS: its own weights re-skin its zero-pose mesh to within a millimetre (see skinning.py)."""
    shape = body.default_shape()
    zero = _rest(body, shape)
    bo = body.forward(_random_pose(body, 2, 0.3, seed=3), None, shape)
    w = nearest_skinning_weights(zero.vertices[0].numpy(), zero.vertices[0].numpy(), body.skinning_weights)
    np.testing.assert_array_equal(w, body.skinning_weights.numpy())
    out = lbs(zero.vertices[0], torch.from_numpy(w), skinning_transforms(bo.bone_transforms, zero.bone_transforms[0]))
    err = (out - bo.vertices).norm(dim=-1)
    assert float(err.mean()) < 2e-4 and float(err.max()) < 5e-3, (float(err.mean()), float(err.max()))
    assert float((bo.vertices - zero.vertices).norm(dim=-1).max()) > 0.05


def test_garment_bones_and_pose_features(body):
    parents = body.bone_parents
    w = np.zeros((2, len(body.bone_names)), np.float32)
    j = body.bone_index("lowerarm01.L")
    w[0, j] = 1.0
    w[1, 0] = 1.0
    bones = garment_bones(w, parents)
    assert j in bones and 0 not in bones
    for b in bones:  # closed under ancestors (root excluded)
        p = parents[b]
        assert p in bones or p <= 0
    f = pose_features(np.zeros((2, len(body.bone_names), 3), np.float32), bones)
    np.testing.assert_allclose(f.numpy(), np.tile([1, 0, 0, 0, 1, 0], (2, len(bones))), atol=1e-7)
    with pytest.raises(SkinfreeError):
        garment_bones(w[1:], parents)


def test_inverse_lbs_rejects_singular_blend():
    t = torch.eye(4).repeat(1, 2, 1, 1)
    t[0, 1, :3, :3] = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # half of a rotation by pi about z
    w = torch.tensor([[0.5, 0.5]])
    with pytest.raises(SkinfreeError, match="singular"):
        inverse_lbs(torch.zeros(1, 1, 3), w, t)


# ------------------------------------------------------------------------------------------- synthetic data
def _patch_template(tiny_dataset) -> GarmentTemplate:
    """A small chest-and-shoulder patch of the real t-shirt (~200 vertices), so that training is fast."""
    tpl = tiny_dataset.template("tshirt")
    v, f = tpl.vertices, tpl.faces
    centre = v[np.argmax(v[:, 0])]  # the left sleeve end: moved by the arm bones
    keep_f = f[(np.linalg.norm(v[f] - centre, axis=-1) < 0.22).all(1)]
    used = np.unique(keep_f)
    remap = -np.ones(len(v), np.int64)
    remap[used] = np.arange(len(used))
    return GarmentTemplate("patch", "custom", v[used], remap[keep_f], body_shape=tpl.body_shape)


def _make_synthetic_dataset(root, body, tiny_dataset, clips: int = 3, frames: int = 8):
    """A dataset whose 'simulation' is a known smooth function of the pose: LBS(template + D(pose))."""
    tpl = _patch_template(tiny_dataset)
    tpl.save(template_path(root, tpl.name))
    sk = SkinnedGarment(body, tpl)
    shape = tpl.body_shape
    rng = np.random.default_rng(0)
    feat_dim = 6 * len(sk.bones)
    coef = (rng.normal(size=(feat_dim, 4)) / np.sqrt(feat_dim)).astype(np.float32)
    freqs = rng.normal(size=(4, 3)).astype(np.float32) * 4.0
    plan, split = {}, {"train": [], "test": []}
    for k in range(clips):
        cid = f"patch__s0__syn_{k:02d}"
        t = np.arange(frames, dtype=np.float32)[:, None]
        poses = np.zeros((frames, len(body.bone_names), 3), np.float32)
        phase = rng.uniform(0, 6, size=(len(sk.bones), 3)).astype(np.float32)
        poses[:, sk.bones] = 0.5 * np.sin(0.5 * t[:, :, None] + phase[None])
        poses[:, 0, 2] = 0.3 * k  # turn the whole body: the body-frame regressors must not care
        trans = np.concatenate([0.05 * t, np.zeros_like(t), 0.01 * t], 1).astype(np.float32)
        bo = body.forward(torch.from_numpy(poses), torch.from_numpy(trans), shape)
        c = torch.tanh(pose_features(poses, sk.bones) @ torch.from_numpy(coef))  # (T, 4)
        basis = torch.sin(torch.from_numpy(tpl.vertices) @ torch.from_numpy(freqs).T)  # (N, 4)
        disp = 0.015 * torch.stack([c @ basis.T, (c.roll(1, 1)) @ basis.T, -(c @ basis.T)], -1)
        g = sk.pose(torch.from_numpy(tpl.vertices) + disp, sk.transforms(bo.bone_transforms, shape))
        atomic_save_npz(root / "clips" / f"{cid}.npz", poses=poses, root_translation=trans, fps=np.array(30.0),
                        bone_names=np.array(body.bone_names), body_shape=shape,
                        garment_vertices=g.numpy().astype(np.float32))
        sp = "test" if k == clips - 1 else "train"
        split[sp].append(cid)
        plan[cid] = {"template": "patch", "shape_id": "s0", "motion": f"syn_{k:02d}", "split": sp, "seed": k,
                     "num_frames": frames, "fps": 30.0, "kind": "syn"}
    atomic_write_json(root / "manifest.json", {
        "format": "skinfree-dataset", "version": 1, "body": "anny", "body_shapes": {"s0": shape.tolist()},
        "templates": {"patch": {"garment_type": "custom", "num_vertices": tpl.num_vertices}},
        "clips": plan, "split": split, "plan_digest": "synthetic"})
    return GarmentDataset(root)


@pytest.fixture(scope="module")
def synthetic(tmp_path_factory, body, tiny_dataset):
    return _make_synthetic_dataset(tmp_path_factory.mktemp("syn"), body, tiny_dataset)


_FAST = {
    "lbs": ("lbs", {"steps": 150, "hidden": 64, "batch_size": 8, "lr": 3e-3}),
    "lbs_posed_loss": ("lbs", {"steps": 150, "hidden": 64, "batch_size": 8, "lr": 3e-3, "loss_space": "posed"}),
    "mlp3d": ("mlp3d", {"steps": 150, "hidden": 64, "batch_size": 8, "lr": 3e-3}),
    "gcn3d": ("gcn3d", {"steps": 300, "hidden": 32, "layers": 2, "batch_size": 4, "lr": 3e-3}),
}


@pytest.mark.parametrize("case", list(_FAST))
def test_regressor_overfits_and_round_trips(case, synthetic, tmp_path):
    name, cfg = _FAST[case]
    cls = get_baseline(name)
    model = cls()
    model.fit(synthetic, "patch", dict(cfg), tmp_path / name, progress=False)
    meta = json.loads((tmp_path / name / "baseline.json").read_text())["meta"]
    assert meta["final_loss"] * 10 < meta["loss_start"], meta
    assert not list((tmp_path / name).glob(".train_state*"))  # cleaned up once finished
    clip = synthetic.load_clip(synthetic.clip_ids("train")[0])
    args = (clip.motion.poses, clip.motion.root_translation, clip.body_shape)
    pred = model.predict(*args)
    assert pred.shape == clip.garment_vertices.shape and pred.dtype == np.float32
    again = cls.load(tmp_path / name).predict(*args)
    np.testing.assert_array_equal(pred, again)
    np.testing.assert_array_equal(pred, predict_baseline(tmp_path / name, *args))
    # predict() agrees with training: far better than the untrained start (skinned or rigidly carried template)
    tpl = synthetic.template("patch")
    bo = synthetic.pose_body(clip)
    if name == "lbs":
        sk = SkinnedGarment(model.body, tpl)
        start = sk.pose(torch.from_numpy(tpl.vertices), sk.transforms(bo.bone_transforms, clip.body_shape)).numpy()
    else:
        zero = _rest(model.body, clip.body_shape).root_transform[0]
        start = from_body_frame(to_body_frame(torch.from_numpy(tpl.vertices), zero).expand(len(pred), -1, -1),
                                bo.root_transform).numpy()
    err = np.sqrt(((pred - clip.garment_vertices) ** 2).sum(-1).mean())
    ref = np.sqrt(((start - clip.garment_vertices) ** 2).sum(-1).mean())
    assert err < 0.4 * ref, (err, ref)


def test_fit_is_a_no_op_when_already_trained(synthetic, tmp_path):
    cfg = {"steps": 20, "hidden": 16, "batch_size": 4}
    get_baseline("lbs")().fit(synthetic, "patch", cfg, tmp_path, progress=False)
    stamp = os.stat(tmp_path / "model.safetensors").st_mtime_ns
    m = get_baseline("lbs")()
    m.fit(synthetic, "patch", cfg, tmp_path, progress=False)
    assert os.stat(tmp_path / "model.safetensors").st_mtime_ns == stamp
    assert m.trained
    get_baseline("lbs")().fit(synthetic, "patch", {**cfg, "steps": 21}, tmp_path, progress=False)
    assert os.stat(tmp_path / "model.safetensors").st_mtime_ns != stamp  # another config retrains


def test_train_adam_resumes_exactly(tmp_path):
    def make():
        torch.manual_seed(0)
        return torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))

    x = torch.randn(64, 3, generator=torch.Generator().manual_seed(1))
    y = x.sum(1, keepdim=True).sin()

    def loss_of(net, stop_at=None):
        calls = {"n": 0}

        def fn(gen):
            calls["n"] += 1
            if stop_at is not None and calls["n"] > stop_at:
                raise KeyboardInterrupt
            i = torch.randint(0, 64, (16,), generator=gen)
            return ((net(x[i]) - y[i]) ** 2).mean()
        return fn

    ref = make()
    ref_losses = train_adam(ref, loss_of(ref), steps=60, lr=1e-2, out_dir=tmp_path / "a", digest="d",
                            ckpt_every=20, progress=False)
    net = make()
    with pytest.raises(KeyboardInterrupt):
        train_adam(net, loss_of(net, stop_at=50), steps=60, lr=1e-2, out_dir=tmp_path / "b", digest="d",
                   ckpt_every=20, progress=False)
    net2 = make()
    losses = train_adam(net2, loss_of(net2), steps=60, lr=1e-2, out_dir=tmp_path / "b", digest="d",
                        ckpt_every=20, progress=False)
    assert len(losses) == 60
    np.testing.assert_allclose(losses, ref_losses, rtol=1e-6)
    for a, b in zip(ref.state_dict().values(), net2.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_entry_points_and_errors(synthetic, tmp_path):
    with pytest.raises(SkinfreeError, match="unknown baseline"):
        get_baseline("nope")
    assert {"lbs", "mlp3d", "gcn3d", "it_lbs", "lbs_it", "auto_uv"} <= set(baseline_names())
    with pytest.raises(SkinfreeError, match="unknown config key"):
        fit_baseline("lbs", synthetic.root, "patch", tmp_path / "x", overrides=["stepz=3"], progress=False)
    with pytest.raises(SkinfreeError, match="no garment template"):
        fit_baseline("lbs", synthetic.root, "nope", tmp_path / "x", progress=False)
    out = fit_baseline("lbs", synthetic.root, "patch", tmp_path / "lbs", overrides=["displacement=false"],
                           progress=False)
    clip = synthetic.load_clip(synthetic.clip_ids("test")[0])
    pred = predict_baseline(out, clip.motion.poses, clip.motion.root_translation, clip.body_shape)
    assert pred.shape == clip.garment_vertices.shape and np.isfinite(pred).all()
    m = load_any(out)
    with pytest.raises(SkinfreeError, match="poses must be"):
        m.predict(clip.motion.poses[:, :5], clip.motion.root_translation, clip.body_shape)
    with pytest.raises(SkinfreeError, match="root_translation"):
        m.predict(clip.motion.poses, clip.motion.root_translation[:2], clip.body_shape)
    with pytest.raises(SkinfreeError, match="body_shape"):
        m.predict(clip.motion.poses, clip.motion.root_translation, clip.body_shape[:2])
    with pytest.raises(SkinfreeError, match="no trained baseline"):
        predict_baseline(tmp_path / "empty", clip.motion.poses, clip.motion.root_translation, clip.body_shape)
    with pytest.raises(SkinfreeError, match="not 'mlp3d'"):
        get_baseline("mlp3d").load(out)
    (out / "model.safetensors").write_bytes(b"garbage")
    with pytest.raises(SkinfreeError, match="corrupt"):
        load_any(out)


def test_prepared_clip_fields(tiny_dataset):
    from skinfree.baselines.common import prepare_clips

    clips = prepare_clips(tiny_dataset, "tshirt", split=None)
    assert all(isinstance(c, PreparedClip) for c in clips) and len(clips) == len(tiny_dataset.clip_ids())
    c = clips[0]
    assert c.body.bone_transforms.shape[:2] == (c.poses.shape[0], c.poses.shape[1])
    with pytest.raises(SkinfreeError, match="no finished"):
        prepare_clips(tiny_dataset, "tshirt", split="nope")
