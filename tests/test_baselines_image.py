"""Baselines built on the image-transfer networks: IT + LBS, LBS + IT, Auto-UV, network ablation configs."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch

from skinfree.baselines import NETWORK_ABLATIONS, ablation_overrides, get_baseline, load_any
from skinfree.baselines.auto_uv import build_uv_raster
from skinfree.baselines.common import prepare_clips
from skinfree.baselines.image_base import ImageVariantConfig, render_pair
from skinfree.baselines.image_lbs import ITLBSBaseline, LBSITBaseline
from skinfree.errors import SkinfreeError
from skinfree.fusion.fuse import Fuser, FusionConfig
from skinfree.geometry.frames import from_body_frame, to_body_frame
from skinfree.render.encoding import decode_normals
from skinfree.render.renderer import AttributeRenderer

pytest.importorskip("xatlas")  # auto_uv needs it (an optional dependency); the rest does not

RES = 64  # the tiny dataset's render cache is built at this size by the render tests as well


def _rmse(a, b) -> float:
    return float(torch.as_tensor(a - b).norm(dim=-1).pow(2).mean().sqrt())


def _ready(cls, dataset, template="tshirt"):
    """A variant with its data prepared as ``fit`` does, without training."""
    m = cls()
    m.config = ImageVariantConfig()
    m.body, m.template = dataset.body(), dataset.template(template)
    m._open_cache(dataset, RES, 30.0, 0.05, None)
    m._prepare(dataset, template)
    m._clips = {c.clip_id: c for c in prepare_clips(dataset, template, split=None)}
    return m


def _read_back(m, pos_img):
    """Vertices read from decoded position images through the variant's raster (the fusion's readout)."""
    fu = Fuser(m.fuse_template(), m.template.faces, m.raster(), "tshirt", FusionConfig.preset("init"))
    return fu(m.enc.decode(pos_img, dim=2), None).vertices


def test_it_lbs_targets_are_the_unposed_simulation(tiny_dataset):
    m = _ready(ITLBSBaseline, tiny_dataset)
    tv = torch.from_numpy(m.template.vertices)

    def plain_skinning(cid, k):
        c = m._clips[cid]
        return m.skin.pose(tv, m.skin.transforms(c.body.bone_transforms[k:k + 1], c.body_shape))

    # the frame where plain skinning of the template is farthest from the simulation
    cid, k = max(((cid, k) for cid in tiny_dataset.clip_ids() for k in range(m._clips[cid].garment.shape[0])),
                 key=lambda ck: _rmse(plain_skinning(*ck), torch.from_numpy(m._clips[ck[0]].garment[ck[1]:ck[1] + 1])))
    c = m._clips[cid]
    item = m._item(cid, k)
    canon_bf = _read_back(m, item["target_pos"][None])
    root0 = m.skin.canon.rest(c.body_shape).root_transform
    canon = from_body_frame(canon_bf, root0)
    posed = m.skin.pose(canon, m.skin.transforms(c.body.bone_transforms[k:k + 1], c.body_shape))
    gt = torch.from_numpy(c.garment[k:k + 1])
    plain = plain_skinning(cid, k)
    err, ref = _rmse(posed, gt), _rmse(plain, gt)
    assert err < 0.004 and err < 0.3 * ref, (err, ref)  # the readout at 64 px costs a few millimetres
    # the template and body images are our method's
    ours = m.cache.frame_images(cid, k)
    for key in ("template_pos", "template_nrm", "body_pos", "body_nrm", "mask"):
        assert torch.equal(item[key], ours[key])
    assert not torch.equal(item["target_pos"], ours["target_pos"])
    n = decode_normals(item["target_nrm"], normalize=True, dim=1)
    assert torch.isfinite(n).all()


def test_lbs_it_inputs_are_the_skinned_template(tiny_dataset):
    m = _ready(LBSITBaseline, tiny_dataset)
    cid = tiny_dataset.clip_ids()[0]
    c = m._clips[cid]
    k = 11
    item = m._item(cid, k)
    got = _read_back(m, item["template_pos"][None])
    bo = c.body
    lbs = m.skin.pose(m.skin.canonical_template(c.body_shape), m.skin.transforms(bo.bone_transforms[k:k + 1],
                                                                                   c.body_shape))
    expect = to_body_frame(lbs, bo.root_transform[k:k + 1])
    assert _rmse(got, expect) < 0.004
    ours = m.cache.frame_images(cid, k)
    assert torch.equal(item["target_pos"], ours["target_pos"]) and torch.equal(item["body_nrm"], ours["body_nrm"])
    assert item["template"] != ours["template"]  # one name per frame: no shared garment encoding


def test_variants_on_our_base_take_our_networks_and_the_garment_name(tiny_dataset):
    from skinfree.baselines.image_base import FrameItems
    from skinfree.baselines.image_lbs import ITLBSOurBase, LBSITOurBase

    cfg = ImageVariantConfig()
    paper, ours = cfg.train_cfg(), cfg.train_cfg("ridge")
    assert paper.model.base == "template" and paper.model.decoder.skip_channels == 0
    assert ours.model.base == "ridge" and ours.model.base_anchor and ours.model.decoder.skip_channels > 0
    assert not cfg.train_cfg("ridge", anchor=False).model.base_anchor
    with pytest.raises(SkinfreeError, match="model.base=ridge only"):
        ImageVariantConfig(train_overrides=["model.base=template", "model.base_anchor=false",
                                            "model.base_kernel=0"]).train_cfg("ridge")
    m = _ready(LBSITOurBase, tiny_dataset)
    cid = tiny_dataset.clip_ids()[0]
    items = FrameItems(m, [cid], lags=(3,))
    item = items.frame(cid, 5)
    assert item["template"] == "tshirt"  # one ridge base per garment
    assert torch.equal(item["body_pos_history"][0], m.cache.body_pos(cid, 2))
    assert items.templates == ["tshirt"] and items.garment_bone_weight("tshirt").shape[1] == 1
    assert ITLBSOurBase.anchor is False and ITLBSOurBase.base == LBSITOurBase.base == "ridge"


def test_uv_raster_reads_back_a_mesh(tiny_dataset):
    from skinfree.render.image_dataset import RenderCache

    cache = RenderCache(tiny_dataset, RES)
    tv = cache.template_vertices("tshirt")
    faces = tiny_dataset.template("tshirt").faces
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = build_uv_raster(tv, faces, len(tv), None, RES, name="tshirt")
    assert r.num_views == 1 and r.height == r.width == RES and torch.equal(r.faces, torch.from_numpy(faces))
    assert r.meta["charts"] > 1  # an atlas of several islands
    cid = tiny_dataset.clip_ids()[0]
    g = torch.from_numpy(np.array(cache.clip_attributes(cid).garment(slice(0, 16, 5))))
    rend = AttributeRenderer(r)
    pos, _ = render_pair(rend, g[..., :3], g[..., 3:], None, cache.encoding())
    fu = Fuser(tv, faces, r, "tshirt", FusionConfig.preset("init+Le"))
    out = fu(cache.encoding().decode(pos, dim=2), None)
    assert fu.plan.num_visible > 0.8 * len(tv)
    assert _rmse(out.vertices, g[..., :3]) < 0.004
    # the per-vertex taps sit on each vertex's own texel: sampling the template's own image returns it
    img, _ = render_pair(rend, torch.from_numpy(tv)[None], None, faces, cache.encoding())
    smp = rend.sample(cache.encoding().decode(img, dim=2))
    ok = smp.weight > 0.99
    assert ok.float().mean() > 0.5
    d = (smp.values[0, ok] - torch.from_numpy(tv)[ok]).norm(dim=-1)
    assert float(d.max()) < 0.01


_TINY_TRAIN = ["iterations=2", "batch_size=2", f"render.image_size={RES}", "data.val_split=null",
               "data.train_max_frames=4", "ckpt_every=1", "val_every=1"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["it_lbs", "lbs_it", "auto_uv", "it_lbs_base", "lbs_it_base"])
def test_image_variant_trains_predicts_and_round_trips(name, tiny_dataset, tmp_path):
    cfg = {"train_overrides": _TINY_TRAIN, "init_steps": 2, "fusion_steps": 2, "predict_batch": 2}
    m = get_baseline(name)()
    m.fit(tiny_dataset, "tshirt", cfg, tmp_path / name, progress=False)
    assert (tmp_path / name / "run" / "pos" / "model.safetensors").exists()
    clip = tiny_dataset.load_clip(tiny_dataset.clip_ids()[0])
    args = (clip.motion.poses[:3], clip.motion.root_translation[:3], clip.body_shape)
    pred = m.predict(*args)
    assert pred.shape == (3, clip.garment_vertices.shape[1], 3) and np.isfinite(pred).all()
    # near the garment (a 2-step network changes little): within 10 cm of the simulation everywhere
    assert np.linalg.norm(pred - clip.garment_vertices[:3], axis=-1).max() < 0.1
    again = load_any(tmp_path / name).predict(*args)
    np.testing.assert_allclose(pred, again, atol=1e-6)
    stamp = (tmp_path / name / "baseline.json").stat().st_mtime_ns
    get_baseline(name)().fit(tiny_dataset, "tshirt", cfg, tmp_path / name, progress=False)  # trained: no-op
    assert (tmp_path / name / "baseline.json").stat().st_mtime_ns == stamp
    # another fusion preset keeps the networks and changes only how it predicts
    weights = (tmp_path / name / "run" / "pos" / "model.safetensors").stat().st_mtime_ns
    other = "full" if m.config.fusion_preset != "full" else "init"
    get_baseline(name)().fit(tiny_dataset, "tshirt", {**cfg, "fusion_preset": other}, tmp_path / name,
                             progress=False)
    assert (tmp_path / name / "run" / "pos" / "model.safetensors").stat().st_mtime_ns == weights
    again = load_any(tmp_path / name)
    assert again.config.fusion_preset == other and again.fuser.config.mode == "paper"


def test_network_ablation_configs_build():
    from skinfree.model.network import TransferNet
    from skinfree.train.config import make_train_config

    assert set(NETWORK_ABLATIONS) == {"no_body_attn", "resnet_encoder", "template_base", "no_kernel",
                                      "no_anchor", "no_history", "no_anchor_gain",
                                      "anchor_gain_all", "no_garment_bones", "components_32"}
    with pytest.raises(SkinfreeError, match="unknown network ablation"):
        ablation_overrides("nope")
    cfgs = {n: make_train_config(None, ablation_overrides(n)) for n in NETWORK_ABLATIONS}
    assert cfgs["no_body_attn"].model.refine.body_attention is False
    assert cfgs["resnet_encoder"].model.encoder.arch == "resnet50"
    assert cfgs["template_base"].model.base == "template" and cfgs["no_body_attn"].model.base == "ridge"
    assert not cfgs["no_anchor"].model.base_anchor and cfgs["no_body_attn"].model.base_anchor
    assert cfgs["no_kernel"].model.base_kernel == 0 and cfgs["no_kernel"].model.base_anchor
    assert cfgs["no_anchor"].model.base_kernel == 0 < cfgs["no_body_attn"].model.base_kernel
    assert cfgs["template_base"].model.base == "template" and not cfgs["template_base"].model.base_anchor
    assert cfgs["no_history"].model.base_history == [] and cfgs["no_body_attn"].model.base_history == [3, 9]
    assert cfgs["no_anchor_gain"].model.base_anchor_gain == 0 and cfgs["no_body_attn"].model.base_anchor_gain == 0.5
    assert not cfgs["anchor_gain_all"].model.base_anchor_gain_loose_only
    assert cfgs["no_body_attn"].model.base_anchor_gain_loose_only
    assert not cfgs["no_garment_bones"].model.base_garment_bones and cfgs["no_body_attn"].model.base_garment_bones
    assert cfgs["components_32"].model.base_components == 32 < cfgs["no_body_attn"].model.base_components
    for cfg in cfgs.values():
        torch.manual_seed(0)
        net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False).eval()
        s = cfg.render.image_size
        x = torch.rand(2, 3, s, s)
        with torch.no_grad():
            y = net(x, torch.rand(2, 3, s, s), base=torch.rand(2, 3, s, s) if net.ridge is not None else None)
        assert y.shape == x.shape and torch.isfinite(y).all()


def test_interrupted_retrain_leaves_no_stale_marker(tiny_dataset, tmp_path, monkeypatch):
    import skinfree.baselines.image_base as image_base

    out = tmp_path / "it"
    out.mkdir()
    (out / "baseline.json").write_text('{"format": "skinfree-baseline", "name": "it_lbs", "meta": {"digest": "old"}}')

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(image_base, "train_frames", interrupted)  # the training the baseline runs
    cfg = {"train_overrides": _TINY_TRAIN}
    with pytest.raises(KeyboardInterrupt):
        get_baseline("it_lbs")().fit(tiny_dataset, "tshirt", cfg, out, progress=False)
    assert not (out / "baseline.json").exists()
