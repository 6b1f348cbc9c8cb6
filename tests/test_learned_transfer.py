"""The pieces that let the transfer network learn past its base: the residual scale, cross-fitted bases and the
pixel path into the decoder."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from skinfree.errors import SkinfreeError
from skinfree.model import TransferNet, predict_views
from skinfree.train import load_run, make_train_config, train
from skinfree.train.checkpoint import load_checkpoint
from skinfree.train.data import collate
from skinfree.train.synthetic import SyntheticFrames
from skinfree.train.trainer import crossfit_bases, crossfit_folds, fit_ridge_base, offset_rms, residual_rms

torch.set_num_threads(1)

TINY = ["render.image_size=16", "model.encoder.patch_size=4", "model.encoder.depth=2", "model.encoder.embed_dim=32",
        "model.encoder.num_heads=2", "model.refine.num_blocks=1", "model.refine.num_heads=2",
        "model.decoder.channels=16", "model.decoder.min_channels=8", "model.decoder.groups=4",
        "model.decoder.res_blocks=1", "batch_size=4", "optim.warmup_steps=2", "log_every=2",
        "model.base_garment_bones=false", "model.base_components=8"]


def tiny(*extra: str):
    return make_train_config(None, TINY + list(extra))


def _template_base_net(frames: int):
    """A tiny template-base network with a pixel path, synthetic frames and their collated batch."""
    cfg = tiny("model.decoder.skip_channels=8", "model.base=template", "model.base_anchor=false",
               "model.base_kernel=0")
    ds = SyntheticFrames(frames, 16)
    return TransferNet(cfg.model, 16, load_pretrained=False), ds, collate([ds[i] for i in range(frames)])


def test_the_pixel_path_starts_at_the_base_and_changes_the_output_per_pixel():
    net, _, b = _template_base_net(4)
    out = predict_views(net, b["template_pos"], b["body_pos"])
    torch.testing.assert_close(out, b["template_pos"])  # zero-initialised output layer
    torch.nn.init.normal_(net.decoder.out.weight, std=0.1)
    with torch.no_grad():
        base = b["template_pos"].clone()
        base2 = base.clone()
        base2[..., 5, 7] += 0.5  # one pixel of the base image, which the encoder never sees
        d = ((predict_views(net, b["template_pos"], b["body_pos"], base=base2) - base2)
             - (predict_views(net, b["template_pos"], b["body_pos"], base=base) - base)).abs()
    # the residual answers to that pixel where it is, through the pixel path alone
    assert float(d[..., 5, 7].max()) > 3 * float(d[..., 12:, :].max())
    no_path = TransferNet(tiny("model.base=template", "model.base_anchor=false", "model.base_kernel=0",
                               "model.decoder.skip_channels=0").model, 16, load_pretrained=False)
    torch.nn.init.normal_(no_path.decoder.out.weight, std=0.1)
    with torch.no_grad():
        r1 = predict_views(no_path, b["template_pos"], b["body_pos"], base=base) - base
        r2 = predict_views(no_path, b["template_pos"], b["body_pos"], base=base2) - base2
    torch.testing.assert_close(r1, r2)  # the paper's decoder sees the tokens only


def test_the_pixel_path_sees_the_offsets_from_the_template_in_units_of_their_rms():
    net, ds, b = _template_base_net(8)
    t, body = b["template_pos"][:, 0], b["body_pos"][:, 0]
    scale = offset_rms(net, ds, "pos", None)
    m = b["mask"][:, 0].expand_as(t) > 0.5
    assert float(scale[0]) == pytest.approx(float((body - t)[m].pow(2).mean().sqrt()), rel=1e-4)
    assert float(scale[1]) == pytest.approx(1e-6)  # the template base has no offset: floored, not zero
    net.offset_scale.copy_(scale)
    px = net.pixel_inputs(t, body, t)
    assert px.shape == (8, 15, 16, 16)
    torch.testing.assert_close(px[:, 9:12], (body - t) / scale[0])
    off = px[:, 9:12][m]
    assert 0.5 < float(off.pow(2).mean().sqrt()) < 2.0  # order one, whatever the images' own scale


def test_the_residual_scale_multiplies_the_decoders_output():
    cfg = tiny("model.base=template", "model.base_anchor=false", "model.base_kernel=0")
    net = TransferNet(cfg.model, 16, load_pretrained=False)
    torch.nn.init.normal_(net.decoder.out.weight, std=0.1)
    ds = SyntheticFrames(2, 16)
    b = collate([ds[i] for i in range(2)])
    full = predict_views(net, b["template_pos"], b["body_pos"]) - b["template_pos"]
    net.residual_scale.fill_(0.25)
    quarter = predict_views(net, b["template_pos"], b["body_pos"]) - b["template_pos"]
    torch.testing.assert_close(quarter, 0.25 * full)
    with pytest.raises(SkinfreeError, match="residual_scale"):
        tiny("model.residual_scale=-1")
    with pytest.raises(SkinfreeError, match="residual_scale"):
        tiny("model.residual_scale=big")


def test_crossfit_folds_keep_a_clips_frames_together_and_use_every_fold():
    clips = ["c"] * 3 + ["a"] * 2 + ["b"] * 4 + ["d"]
    f = crossfit_folds(clips, 3)
    for c in set(clips):
        assert len({int(k) for k, x in zip(f, clips) if x == c}) == 1
    assert sorted(set(f.tolist())) == [0, 1, 2]
    assert set(crossfit_folds(["a", "b"], 5).tolist()) == {0, 1}  # fewer clips than folds: one clip a fold
    assert set(crossfit_folds(["a", "a"], 5).tolist()) == {0}
    with pytest.raises(SkinfreeError, match="base_crossfit"):
        tiny("model.base=ridge", "model.base_crossfit=1")


def test_crossfitted_bases_come_from_ridges_that_never_saw_the_clip():
    cfg = tiny("model.base=ridge", "model.base_crossfit=4", "model.base_kernel=3")
    tr = SyntheticFrames(48, 16, clips=4)
    net = TransferNet(cfg.model, 16, load_pretrained=False)
    fit_ridge_base(net, tr, "pos", quiet=True)
    oof = crossfit_bases(cfg, tr, "pos")
    b = collate([tr[i] for i in range(len(tr))])
    inside = net.ridge(b["template"], b["body_pos"], b["body_pos_history"])
    assert oof.shape == inside.shape
    # a kernel ridge fits its own frames better than frames of clips it did not see
    assert residual_rms(net, tr, "pos", oof) > 1.2 * residual_rms(net, tr, "pos", None)
    # one clip cannot be held out: its frames keep the base fitted on them, and a warning says so
    one = SyntheticFrames(12, 16, clips=1)
    fit_ridge_base(net, one, "pos", quiet=True)
    b1 = collate([one[i] for i in range(len(one))])
    torch.testing.assert_close(crossfit_bases(cfg, one, "pos"),
                               net.ridge(b1["template"], b1["body_pos"], b1["body_pos_history"]).float())


def test_a_run_with_every_piece_trains_over_crossfitted_bases_and_beats_its_base(tmp_path):
    cfg = tiny("model.base=ridge", "model.base_crossfit=4", "model.residual_scale=auto",
               "model.decoder.skip_channels=8", "iterations=40", "val_every=20", "ckpt_every=40", "optim.lr=3e-3")
    tr = SyntheticFrames(48, 16, clips=4)
    va = SyntheticFrames(16, 16, seed=1)
    run = train(cfg, tr, va, tmp_path / "run", modality="pos", quiet=True)
    models, saved = load_run(run)
    net = models["pos"]
    assert saved.model.residual_scale == "auto" and 0 < float(net.residual_scale) < 0.5  # set from the residual
    assert net.decoder.skip is not None and (net.offset_scale != 1).all()  # set from the training frames
    hist = load_checkpoint(run / "pos", with_optim=False)[2]["history"]
    assert hist[-1]["mae"] < hist[-1]["baseline_mae"]
    b = collate([va[i] for i in range(4)])
    base = net.ridge(b["template"], b["body_pos"], b["body_pos_history"])
    out = predict_views(net, b["template_pos"], b["body_pos"], names=b["template"], history=b["body_pos_history"])
    assert not torch.equal(out, base)  # the trained residual is not zero
    assert np.isfinite(float(out.detach().sum()))


def test_trainable_blocks_freeze_pretrained_weights_only(tmp_path):
    from skinfree.model.config import EncoderConfig
    from skinfree.model.encoder import build_encoder

    cfg = EncoderConfig(timm_name="vit_tiny_patch16_224", patch_size=8, depth=2, embed_dim=32, num_heads=2,
                        trainable_blocks=1)
    enc = build_encoder(cfg, 16)  # random init: frozen random blocks would cripple the network
    assert all(p.requires_grad for p in enc.parameters())
    f = tmp_path / "vit.pth"
    torch.save(enc.vit.state_dict(), f)
    cfg.weights = str(f)
    frozen = build_encoder(cfg, 16)
    assert not all(p.requires_grad for p in frozen.parameters()) and any(p.requires_grad for p in frozen.parameters())
