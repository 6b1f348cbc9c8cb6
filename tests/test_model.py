"""Transfer network: shapes, masked loss, freezing, pretrained weight layouts, bad input."""

from __future__ import annotations

import copy

import pytest
import torch

from skinfree.errors import SkinfreeError
from skinfree.model import (DecoderConfig, EncoderConfig, ModelConfig, RefineConfig, TransferNet, TransferPredictor,
                            masked_l1, predict_views)
from skinfree.model.encoder import ViTEncoder, build_encoder

torch.set_num_threads(1)


def tiny_cfg(**kw) -> ModelConfig:
    enc = dict(timm_name="vit_tiny_patch16_224", patch_size=8, depth=4, embed_dim=64, num_heads=2,
               trainable_blocks=2)
    enc.update(kw.pop("encoder", {}))
    return ModelConfig(encoder=EncoderConfig(**enc),
                       refine=RefineConfig(num_blocks=2, num_heads=2, **kw.pop("refine", {})),
                       decoder=DecoderConfig(channels=32, res_blocks=1, min_channels=16), **kw)


def images(n: int, size: int = 32, seed: int = 0) -> torch.Tensor:
    return torch.rand(n, 3, size, size, generator=torch.Generator().manual_seed(seed))


@pytest.mark.parametrize("variant", ["vit", "no_body_attn", "separate_body", "resnet50"])
def test_output_shapes(variant):
    torch.manual_seed(0)
    if variant == "resnet50":
        cfg = tiny_cfg(encoder=dict(arch="resnet50", resnet_dim=64, trainable_blocks=1))
    elif variant == "no_body_attn":
        cfg = tiny_cfg(refine=dict(body_attention=False))
    elif variant == "separate_body":
        cfg = tiny_cfg(separate_body_encoder=True)
    else:
        cfg = tiny_cfg()
    net = TransferNet(cfg, 32)
    t, b = images(3), images(3, seed=1)
    tok = net.encode_garment(t)
    grid = 32 // (16 if variant == "resnet50" else 8)
    assert tok.shape == (3, grid * grid, 64)
    out = net(t, b)
    assert out.shape == (3, 3, 32, 32)
    # The decoder's last layer starts at zero: an untrained network copies its template image.
    assert torch.equal(out, t)
    # Multi-view batches fold views into the batch with shared weights.
    tv, bv = t.view(1, 3, 3, 32, 32).repeat(2, 1, 1, 1, 1)[:, :2], b.view(1, 3, 3, 32, 32).repeat(2, 1, 1, 1, 1)[:, :2]
    assert predict_views(net, tv, bv).shape == (2, 2, 3, 32, 32)


def test_body_conditions_output():
    torch.manual_seed(0)
    for body_attention in (True, False):
        net = TransferNet(tiny_cfg(refine=dict(body_attention=body_attention)), 32)
        torch.nn.init.normal_(net.decoder.out.weight, std=0.1)
        t = images(2)
        a, b = net(t, images(2, seed=1)), net(t, images(2, seed=2))
        assert (a - b).abs().max() > 1e-4


def test_wrong_resolution_is_refused():
    net = TransferNet(tiny_cfg(), 32)
    with pytest.raises(SkinfreeError, match="48x48 but this network takes 32x32"):
        net(images(1, 48), images(1, 48))
    with pytest.raises(SkinfreeError, match="must be"):
        net(torch.rand(1, 1, 32, 32), images(1))


def test_masked_loss_ignores_pixels_outside_the_mask():
    g = torch.Generator().manual_seed(0)
    pred, tgt = torch.rand(2, 2, 3, 16, 16, generator=g), torch.rand(2, 2, 3, 16, 16, generator=g)
    mask = (torch.rand(2, 2, 1, 16, 16, generator=g) > 0.5).float()
    base = masked_l1(pred, tgt, mask)
    assert base.shape == (2,)
    noisy = pred + (1 - mask) * 10 * torch.randn(pred.shape, generator=g)
    assert torch.allclose(masked_l1(noisy, tgt, mask), base)
    inside = pred + mask * 0.1
    assert (masked_l1(inside, tgt, mask) - base).abs().min() > 1e-4
    # Summed over views (paper eqs. 3-4).
    per_view = [masked_l1(pred[:, v:v + 1], tgt[:, v:v + 1], mask[:, v:v + 1]) for v in range(2)]
    assert torch.allclose(base, per_view[0] + per_view[1])
    # Its gradient is zero outside the mask.
    p = pred.clone().requires_grad_()
    masked_l1(p, tgt, mask).sum().backward()
    assert p.grad[(mask == 0).expand_as(p)].abs().max() == 0
    assert p.grad[(mask == 1).expand_as(p)].abs().min() > 0


def test_only_last_two_encoder_blocks_get_gradient(tmp_path):
    torch.manual_seed(0)
    f = tmp_path / "vit.pth"
    torch.save(TransferNet(tiny_cfg(), 32).encoder.vit.state_dict(), f)  # freezing applies to loaded weights only
    net = TransferNet(tiny_cfg(encoder=dict(weights=str(f))), 32)
    torch.nn.init.normal_(net.decoder.out.weight, std=0.1)  # zero init would block all gradients
    net(images(2), images(2, seed=1)).square().mean().backward()
    vit = net.encoder.vit
    for name, p in [("cls_token", vit.cls_token), ("pos_embed", vit.pos_embed),
                    *[(f"patch_embed.{n}", q) for n, q in vit.patch_embed.named_parameters()],
                    *[(f"blocks.{i}.{n}", q) for i in (0, 1) for n, q in vit.blocks[i].named_parameters()]]:
        assert not p.requires_grad and p.grad is None, name
    for name, p in [*[(f"blocks.{i}.{n}", q) for i in (2, 3) for n, q in vit.blocks[i].named_parameters()],
                    *[(f"norm.{n}", q) for n, q in vit.norm.named_parameters()]]:
        assert p.grad is not None and p.grad.abs().sum() > 0, name
    for mod in (net.refine, net.decoder):
        assert all(p.grad is not None for p in mod.parameters())


def test_trainable_blocks_all_and_too_many():
    net = TransferNet(tiny_cfg(encoder=dict(trainable_blocks=-1)), 32)
    assert all(p.requires_grad for p in net.parameters())
    with pytest.raises(SkinfreeError, match="trainable_blocks=9 but the encoder has 4"):
        TransferNet(tiny_cfg(encoder=dict(trainable_blocks=9)), 32)


def _enc_cfg(**kw) -> EncoderConfig:
    d = dict(timm_name="vit_tiny_patch16_224", patch_size=8, depth=2, embed_dim=64, num_heads=2, trainable_blocks=-1)
    d.update(kw)
    return EncoderConfig(**d)


def _dino_layout(sd: dict) -> dict:
    """A DINO training checkpoint: teacher/student wrappers, prefixes and a projection head."""
    head = {"head.mlp.0.weight": torch.randn(8, 64), "head.last_layer.weight_g": torch.ones(8, 1)}
    return {"teacher": {**{f"backbone.{k}": v for k, v in sd.items()}, **head},
            "student": {**{f"module.backbone.{k}": v + 1 for k, v in sd.items()}},
            "epoch": 100}


def test_weights_in_both_layouts_load_identically(tmp_path):
    from safetensors.torch import save_file

    torch.manual_seed(1)
    src = ViTEncoder(_enc_cfg(), 32)
    sd = {k: v.clone() for k, v in src.vit.state_dict().items()}
    timm_file = tmp_path / "timm.safetensors"
    save_file({**sd, "head.weight": torch.randn(10, 64), "head.bias": torch.zeros(10)}, str(timm_file))
    timm_pth = tmp_path / "timm.pth"
    torch.save({"state_dict": sd}, timm_pth)
    dino_file = tmp_path / "dino_full_checkpoint.pth"
    torch.save(_dino_layout(sd), dino_file)
    dino_flat = tmp_path / "dino_deitsmall_pretrain.pth"
    torch.save(sd, dino_flat)
    x = images(2)
    ref = src(x)
    outs = []
    for f in (timm_file, timm_pth, dino_file, dino_flat):
        torch.manual_seed(99)  # a different random init, overwritten by the file
        enc = build_encoder(_enc_cfg(weights=str(f)), 32)
        outs.append(enc(x))
    for o in outs:
        assert torch.equal(o, ref)


def test_position_embeddings_are_resampled(tmp_path):
    from safetensors.torch import save_file
    from timm.layers import resample_abs_pos_embed

    torch.manual_seed(2)
    src = ViTEncoder(_enc_cfg(), 24)  # trained at 24 px: 3x3 patches, as DINO at 224 px for a 256 px model
    sd = {k: v.clone() for k, v in src.vit.state_dict().items()}
    a, b = tmp_path / "a.safetensors", tmp_path / "b.pth"
    save_file(sd, str(a))
    torch.save(_dino_layout(sd), b)
    ea = build_encoder(_enc_cfg(weights=str(a)), 32)
    eb = build_encoder(_enc_cfg(weights=str(b)), 32)
    assert ea.vit.pos_embed.shape == (1, 17, 64)
    expect = resample_abs_pos_embed(sd["pos_embed"], new_size=[4, 4], old_size=[3, 3], num_prefix_tokens=1)
    assert torch.allclose(ea.vit.pos_embed, expect)
    assert torch.equal(ea.vit.pos_embed[:, 0], sd["pos_embed"][:, 0])  # class token untouched
    x = images(2)
    assert torch.equal(ea(x), eb(x))


def test_bad_weight_files(tmp_path):
    from safetensors.torch import save_file

    deeper = ViTEncoder(_enc_cfg(depth=1), 32).vit.state_dict()
    f = tmp_path / "shallow.safetensors"
    save_file(deeper, str(f))
    with pytest.raises(SkinfreeError, match=r"missing blocks\.1\..*wrong architecture"):
        build_encoder(_enc_cfg(weights=str(f)), 32)
    wide = ViTEncoder(_enc_cfg(embed_dim=96, num_heads=2), 32).vit.state_dict()
    f2 = tmp_path / "wide.pth"
    torch.save(wide, f2)
    with pytest.raises(SkinfreeError, match=r"has shape .*96.*needs .*64"):
        build_encoder(_enc_cfg(weights=str(f2)), 32)
    resnet = tmp_path / "resnet.pth"
    import timm

    torch.save(timm.create_model("resnet18").state_dict(), resnet)
    with pytest.raises(SkinfreeError, match="does not fit"):
        build_encoder(_enc_cfg(weights=str(resnet)), 32)
    corrupt = tmp_path / "corrupt.safetensors"
    corrupt.write_bytes(b"\x00garbage" * 10)
    with pytest.raises(SkinfreeError, match="cannot read weights file"):
        build_encoder(_enc_cfg(weights=str(corrupt)), 32)
    trunc = tmp_path / "trunc.pth"
    torch.save(deeper, trunc)
    trunc.write_bytes(trunc.read_bytes()[:200])
    with pytest.raises(SkinfreeError, match="cannot read weights file"):
        build_encoder(_enc_cfg(weights=str(trunc)), 32)
    with pytest.raises(SkinfreeError, match="does not exist"):
        build_encoder(_enc_cfg(weights=str(tmp_path / "nope.pth")), 32)


def test_resnet_weights_in_imagenet_layout(tmp_path):
    import timm

    torch.manual_seed(3)
    ref = timm.create_model("resnet50", num_classes=1000)
    f = tmp_path / "resnet50.pth"
    torch.save(ref.state_dict(), f)
    enc = build_encoder(EncoderConfig(arch="resnet50", weights=str(f), trainable_blocks=2, resnet_dim=32), 32)
    assert torch.equal(enc.stem[0].weight, ref.conv1.weight)
    assert torch.equal(enc.layer3[5].conv3.weight, ref.layer3[5].conv3.weight)
    # Only the last two bottleneck blocks and the projection train; BatchNorm keeps its statistics.
    assert not enc.layer3[3].conv1.weight.requires_grad and enc.layer3[4].conv1.weight.requires_grad
    enc.train()
    assert not enc.layer3[5].bn1.training


def test_predictor_caches_template_features():
    torch.manual_seed(0)
    nets = {m: TransferNet(tiny_cfg(), 32) for m in ("pos", "nrm")}
    for n in nets.values():
        torch.nn.init.normal_(n.decoder.out.weight, std=0.1)
    ref = copy.deepcopy(nets)
    pred = TransferPredictor(nets)
    calls = []
    for m, n in nets.items():
        orig = n.encode_garment
        n.encode_garment = lambda x, orig=orig, m=m: (calls.append(m), orig(x))[1]
    tmpl = {m: images(2, seed=5 + k) for k, m in enumerate(("pos", "nrm"))}
    for frame in range(3):
        body = {m: images(4, seed=10 + frame).view(2, 2, 3, 32, 32) for m in ("pos", "nrm")}
        out = pred.predict("shirt", tmpl, body)
        for m in ("pos", "nrm"):
            expect = predict_views(ref[m].eval(), tmpl[m].expand(2, 2, 3, 32, 32), body[m])
            assert torch.allclose(out[m], expect, atol=1e-5)
    assert sorted(calls) == ["nrm", "pos"]  # once per garment and modality, not per frame
    pred.predict("skirt", tmpl, body)
    assert len(calls) == 4
    with pytest.raises(SkinfreeError, match="takes 32x32"):
        pred.predict("dress", {"pos": images(2, 64)}, {"pos": torch.rand(1, 2, 3, 64, 64)})


def test_frames_of_one_garment_share_one_template_encoding():
    torch.manual_seed(0)
    net = TransferNet(tiny_cfg(encoder=dict(trainable_blocks=-1)), 32)
    torch.nn.init.normal_(net.decoder.out.weight, std=0.1)
    ta, tb = images(2, seed=1).unsqueeze(0), images(2, seed=2).unsqueeze(0)
    tmpl = torch.cat([ta, tb, ta, ta])  # (4, V=2, 3, H, W): garments a, b, a, a
    body = images(8, seed=3).view(4, 2, 3, 32, 32)
    names = ["a", "b", "a", "a"]
    calls = []
    orig = net.encode_garment
    net.encode_garment = lambda x: (calls.append(x.shape[0]), orig(x))[1]
    grouped = predict_views(net, tmpl, body, names=names)
    grouped.square().sum().backward()
    g1 = {n: p.grad.clone() for n, p in net.named_parameters()}
    net.zero_grad()
    plain = predict_views(net, tmpl, body)
    plain.square().sum().backward()
    assert calls == [4, 8]  # 2 garments x 2 views, then every view of every frame
    assert torch.allclose(grouped, plain, atol=1e-6)
    # Same gradients up to float summation order (relative to each tensor's largest entry).
    bad = [n for n, p in net.named_parameters() if (g1[n] - p.grad).abs().max() > 1e-5 * p.grad.abs().max() + 1e-9]
    assert not bad
    # Mislabelled frames (one name, different images) fall back to encoding each frame.
    calls.clear()
    predict_views(net, tmpl, body, names=["a"] * 4)
    assert calls == [8]


def test_cross_attention_position_code():
    from skinfree.model.refine import Attention, Refiner, sincos_2d

    torch.manual_seed(0)
    attn = Attention(32, 4)
    g = torch.randn(1, 1, 32).expand(2, 16, 32)  # the same garment token at every cell
    b = torch.randn(2, 16, 32)
    plain = attn(g, b)
    assert torch.allclose(plain, plain[:, :1].expand_as(plain), atol=1e-6)  # no way to tell cells apart
    coded = attn(g, b, sincos_2d(4, 32))
    assert (coded - coded[:, :1]).abs().amax() > 1e-3
    assert torch.allclose(attn(g, b, torch.zeros(16, 32)), plain, atol=1e-6)
    # a fixed buffer, not a parameter: checkpoints of both settings load into each other
    a, c = Refiner(32, 1, 4, 2.0, True), Refiner(32, 1, 4, 2.0, True, grid=4)
    assert a.state_dict().keys() == c.state_dict().keys()
    with pytest.raises(SkinfreeError, match="position code is for 16 tokens"):
        c(torch.randn(1, 9, 32), torch.randn(1, 9, 32))
    with pytest.raises(SkinfreeError, match="divisible by 4"):
        sincos_2d(4, 30)


def test_bf16_prediction_keeps_the_ridge_base_in_fp32():
    torch.manual_seed(0)
    nets = {"pos": TransferNet(tiny_cfg(base="ridge", base_components=4), 32).eval()}
    g = torch.Generator().manual_seed(1)
    body = torch.rand(12, 2, 3, 32, 32, generator=g)
    target = body * 0.5 + 0.25
    nets["pos"].ridge.fit("shirt", body, target, torch.ones(2, 1, 32, 32))
    tmpl = {"pos": images(2, seed=5)}
    fp32, bf16 = TransferPredictor(nets), TransferPredictor(nets, precision="bf16")
    # an untrained decoder is zero: bf16 must return the fp32 base bit for bit
    batch = {"pos": body[:4]}
    base = fp32.predict("shirt", tmpl, batch)["pos"]
    out = bf16.predict("shirt", tmpl, batch)["pos"]
    assert out.dtype == torch.float32 and torch.equal(out, base)
    # with a residual, the networks run in bf16: close to fp32, not equal
    torch.nn.init.normal_(nets["pos"].decoder.out.weight, std=0.1)
    fp32.clear_cache()
    bf16.clear_cache()
    a, b = fp32.predict("shirt", tmpl, batch)["pos"], bf16.predict("shirt", tmpl, batch)["pos"]
    diff = (a - b).abs().max()
    assert 0 < diff < 0.05 * (a - base).abs().max()
    with pytest.raises(SkinfreeError, match="unknown precision 'fp16'"):
        TransferPredictor(nets, precision="fp16")


def test_the_decoder_gives_the_same_images_a_few_at_a_time(monkeypatch):
    """Without autograd the decoder runs chunks of images (a cache-sized working set); same images as one batch."""
    from skinfree.model import decoder as dec_mod

    torch.manual_seed(0)
    dec = dec_mod.Decoder(24, 4, 4, DecoderConfig(channels=16, res_blocks=1, min_channels=8, groups=4))
    torch.nn.init.normal_(dec.out.weight, std=0.1)
    tokens = torch.randn(5, 16, 24)
    whole = dec(tokens).detach()  # autograd on: one batch
    monkeypatch.setattr(dec_mod, "INFER_CHUNK_BYTES", 2 * 4 * 8 * 16 * 16)  # two images per chunk
    calls = []
    dec.out.register_forward_hook(lambda mod, inp, out: calls.append(out.shape[0]))
    with torch.no_grad():
        parts = dec(tokens)
    assert calls == [2, 2, 1]
    assert torch.allclose(parts, whole, atol=1e-6)


def test_bf16_on_a_cpu_without_native_bf16_warns_once(monkeypatch, caplog):
    """Emulated bf16 ran the CPU networks 13x slower than fp32 (AVX2 CPU): the user is told, once."""
    from skinfree.model import predictor

    nets = {"pos": TransferNet(tiny_cfg(), 32).eval()}
    monkeypatch.setattr(predictor, "_bf16_checked", False)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: False, raising=False)
    with caplog.at_level("WARNING", logger="skinfree.model.predictor"):
        TransferPredictor(nets, precision="bf16")
        TransferPredictor(nets, precision="bf16")
        TransferPredictor(nets)
    warned = [r for r in caplog.records if "no native bf16" in r.getMessage()]
    assert len(warned) == 1
    assert predictor.native_bf16("cuda") and not predictor.native_bf16("cpu")
    monkeypatch.setattr(predictor, "_bf16_checked", False)
    monkeypatch.setattr(torch.ops.mkldnn, "_is_mkldnn_bf16_supported", lambda: True, raising=False)
    caplog.clear()
    with caplog.at_level("WARNING", logger="skinfree.model.predictor"):
        TransferPredictor(nets, precision="bf16")
    assert not [r for r in caplog.records if "no native bf16" in r.getMessage()]
