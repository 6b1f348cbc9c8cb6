"""Training loop: learning on two garments, exact resume, checkpoints, run folders, bad input."""

from __future__ import annotations

import os
import signal

import numpy as np
import pytest
import torch

from skinfree.errors import SkinfreeError
from skinfree.model import TransferPredictor, predict_views
from skinfree.train import TrainingInterrupted, evaluate_network, load_run, make_train_config, train
from skinfree.train.checkpoint import load_checkpoint, load_model_state, save_checkpoint
from skinfree.train.data import SampleSchedule, collate
from skinfree.train.synthetic import SyntheticFrames

torch.set_num_threads(1)

TINY = ["render.image_size=16", "model.encoder.patch_size=4", "model.encoder.depth=2", "model.encoder.embed_dim=32",
        "model.encoder.num_heads=2", "model.refine.num_blocks=1", "model.refine.num_heads=2",
        "model.decoder.channels=16", "model.decoder.min_channels=8", "model.decoder.groups=4",
        "model.decoder.res_blocks=1", "batch_size=4", "optim.warmup_steps=2", "log_every=2",
        "model.base_garment_bones=false"]  # SyntheticFrames has no body skinning to weigh by


def tiny(*extra: str):
    return make_train_config(None, TINY + list(extra))


def weights(run, m="pos"):
    return load_model_state(run / m / "model.safetensors")[0]


@pytest.mark.slow
def test_training_beats_copy_baseline_on_two_garments(tmp_path):
    cfg = tiny("iterations=120", "val_every=120", "ckpt_every=120", "optim.lr=3e-3")
    garments = ("shirt", "skirt")
    tr = SyntheticFrames(48, 16, templates=garments)
    va = SyntheticFrames(16, 16, templates=garments, seed=1)
    run = train(cfg, tr, va, tmp_path / "run", modality="pos", quiet=True)
    models, saved = load_run(run)
    assert saved == cfg and set(models) == {"pos"}
    hist = load_checkpoint(run / "pos", with_optim=False)[2]["history"]
    assert hist[-1]["step"] == 120 and hist[-1]["mae"] < 0.7 * hist[-1]["baseline_mae"]
    for g in garments:  # one network, both garments improve
        sub = torch.utils.data.Subset(va, [i for i in range(len(va)) if va[i]["template"] == g])
        res = evaluate_network(models["pos"], sub, "pos")
        assert res["mae"] < 0.7 * res["baseline_mae"], (g, res)
    # The TransferPredictor (template features cached per garment) gives the same images as the network.
    batch = collate([va[i] for i in range(6)])
    out = TransferPredictor(models, saved).predict_batch(batch)["pos"]
    direct = predict_views(models["pos"], batch["template_pos"], batch["body_pos"], names=batch["template"],
                           history=batch["body_pos_history"])
    assert torch.allclose(out, direct, atol=1e-5)


class Crash(Exception):
    pass


def test_kill_and_resume_matches_uninterrupted(tmp_path):
    cfg = tiny("iterations=10", "ckpt_every=4", "val_every=5", "optim.lr=2e-3")
    tr, va = SyntheticFrames(12, 16, templates=("a", "b")), SyntheticFrames(4, 16, templates=("a", "b"), seed=1)
    ref = train(cfg, tr, va, tmp_path / "ref", modality="both", quiet=True)

    def crash(m, step):
        if m == "nrm" and step == 7:  # pos finished; nrm dies 3 steps after its step-4 checkpoint
            raise Crash
    with pytest.raises(Crash):
        train(cfg, tr, va, tmp_path / "cut", modality="both", quiet=True, on_step=crash)
    assert load_checkpoint(tmp_path / "cut" / "nrm")[2]["step"] == 4
    with pytest.raises(SkinfreeError, match="pass --resume"):
        train(cfg, tr, va, tmp_path / "cut", modality="both", quiet=True)
    train(cfg, tr, va, tmp_path / "cut", modality="both", resume=True, quiet=True)
    for m in ("pos", "nrm"):
        a, b = weights(ref, m), weights(tmp_path / "cut", m)
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a), m
    sa = load_checkpoint(ref / "nrm")[2]
    sb = load_checkpoint(tmp_path / "cut" / "nrm")[2]
    # the weights are bitwise equal (above); an evaluation's float sums can round differently by CPU (seen: 1e-7)
    assert [h["mae"] for h in sa["history"]] == pytest.approx([h["mae"] for h in sb["history"]], rel=1e-6, abs=0)


KILL_SCRIPT = """
import os, signal, sys, torch
torch.set_num_threads(1)
from skinfree.train import make_train_config, train
from skinfree.train.synthetic import SyntheticFrames
def die(m, step):
    if step == 6:
        os.kill(os.getpid(), signal.SIGKILL)  # no cleanup, no final save
train(make_train_config(None, sys.argv[2:]), SyntheticFrames(12, 16), None, sys.argv[1], modality="pos",
      quiet=True, on_step=die)
"""


@pytest.mark.slow
def test_sigkill_and_resume_matches_uninterrupted(tmp_path):
    import subprocess
    import sys

    over = TINY + ["iterations=9", "ckpt_every=4", "data.val_split=null"]
    script = tmp_path / "job.py"
    script.write_text(KILL_SCRIPT)
    p = subprocess.run([sys.executable, str(script), str(tmp_path / "cut"), *over], capture_output=True,
                       text=True, timeout=120, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert p.returncode == -signal.SIGKILL, p.stderr[-2000:]
    assert load_checkpoint(tmp_path / "cut" / "pos")[2]["step"] == 4
    cfg = make_train_config(None, over)
    train(cfg, SyntheticFrames(12, 16), None, tmp_path / "cut", modality="pos", resume=True, quiet=True)
    ref = train(cfg, SyntheticFrames(12, 16), None, tmp_path / "ref", modality="pos", quiet=True)
    a, b = weights(ref), weights(tmp_path / "cut")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_sigint_saves_and_resumes_exactly(tmp_path):
    cfg = tiny("iterations=8", "ckpt_every=100", "val_every=100", "data.val_split=null")
    tr = SyntheticFrames(12, 16)
    ref = train(cfg, tr, None, tmp_path / "ref", modality="pos", quiet=True)

    def interrupt(m, step):
        if step == 3:
            os.kill(os.getpid(), signal.SIGINT)
    with pytest.raises(TrainingInterrupted, match="interrupted at step 3"):
        train(cfg, tr, None, tmp_path / "cut", modality="pos", quiet=True, on_step=interrupt)
    assert load_checkpoint(tmp_path / "cut" / "pos")[2]["step"] == 3
    train(cfg, tr, None, tmp_path / "cut", modality="pos", resume=True, quiet=True)
    a, b = weights(ref), weights(tmp_path / "cut")
    assert all(torch.equal(a[k], b[k]) for k in a)


def test_resume_config_rules(tmp_path):
    cfg = tiny("iterations=3", "data.val_split=null")
    tr = SyntheticFrames(8, 16)
    run = train(cfg, tr, None, tmp_path / "r", modality="pos", quiet=True)
    with pytest.raises(SkinfreeError, match="optim.lr changed"):
        train(tiny("iterations=3", "data.val_split=null", "optim.lr=1"), tr, None, run, "pos", resume=True)
    # More iterations may be asked for: training continues from step 3.
    train(tiny("iterations=5", "data.val_split=null"), tr, None, run, "pos", resume=True, quiet=True)
    assert load_checkpoint(run / "pos")[2]["step"] == 5
    with pytest.raises(SkinfreeError, match="nothing to resume"):
        train(cfg, tr, None, tmp_path / "empty", "pos", resume=True)


def test_corrupt_checkpoints_are_one_line_errors(tmp_path):
    cfg = tiny("iterations=2", "data.val_split=null")
    run = train(cfg, SyntheticFrames(8, 16), None, tmp_path / "r", modality="pos", quiet=True)
    optim = run / "pos" / "optim.pt"
    optim.write_bytes(b"not a torch file")
    with pytest.raises(SkinfreeError, match="optim.pt is corrupt"):
        train(tiny("iterations=4", "data.val_split=null"), SyntheticFrames(8, 16), None, run, "pos", resume=True)
    model = run / "pos" / "model.safetensors"
    model.write_bytes(model.read_bytes()[:100])
    with pytest.raises(SkinfreeError, match="corrupt") as e:
        load_run(run)
    assert "\n" not in str(e.value)
    # A run whose config no longer matches its weights (edited by hand).
    r2 = train(tiny("iterations=2", "data.val_split=null"), SyntheticFrames(8, 16), None, tmp_path / "r2", "pos",
               quiet=True)
    (r2 / "config.json").write_text((r2 / "config.json").read_text().replace('"depth": 2', '"depth": 3'))
    with pytest.raises(SkinfreeError, match="do not fit the configured network: missing encoder.vit.blocks.2"):
        load_run(r2)
    (run / "config.json").write_text("{ broken")
    with pytest.raises(SkinfreeError, match="not valid JSON"):
        load_run(run)


def test_interrupted_save_rolls_forward_or_back(tmp_path):
    d = tmp_path / "ck"
    w1, w2 = {"w": torch.ones(2)}, {"w": torch.full((2,), 2.0)}
    save_checkpoint(d, w1, {"rng": {}}, {"step": 1})
    # A save killed after its staging folder was complete but before all files were moved.
    st = d / ".staging"
    save_checkpoint(tmp_path / "other", w2, {"rng": {}}, {"step": 2})
    st.mkdir()
    for f in ("model.safetensors", "optim.pt", "state.json"):
        (st / f).write_bytes((tmp_path / "other" / f).read_bytes())
    (st / "COMPLETE").write_text("2")
    os.replace(st / "model.safetensors", d / "model.safetensors")  # one file already moved
    t, o, s = load_checkpoint(d)
    assert s["step"] == 2 and o["step"] == 2 and torch.equal(t["w"], w2["w"]) and not st.exists()
    # A save killed before completion leaves the previous checkpoint in force.
    st.mkdir()
    (st / "model.safetensors").write_bytes(b"partial")
    t, o, s = load_checkpoint(d)
    assert s["step"] == 2 and not st.exists()


def test_dataset_resolution_must_match_the_network(tmp_path):
    with pytest.raises(SkinfreeError, match="dataset images are 32x32 but the network takes 16x16"):
        train(tiny("iterations=1", "data.val_split=null"), SyntheticFrames(4, 32), None, tmp_path / "r", "pos",
              quiet=True)


def test_sample_schedule_is_resumable_and_splits_over_ranks():
    s = SampleSchedule(10, 4, seed=3)
    steps = [s.global_batch(t) for t in range(5)]  # 20 samples = 2 epochs
    flat = [i for b in steps for i in b]
    assert sorted(flat[:10]) == list(range(10)) and sorted(flat[10:]) == list(range(10))
    assert flat[:10] != flat[10:]  # a new order each epoch
    again = SampleSchedule(10, 4, seed=3)
    assert [again.global_batch(t) for t in (4, 2)] == [steps[4], steps[2]]
    assert [again.local_batch(1, r, 2) for r in (0, 1)] == [steps[1][:2], steps[1][2:]]


def test_train_run_on_rendered_frames(tiny_dataset_dir, tmp_path):
    from skinfree.train import train_run

    over = [o for o in TINY if not o.startswith("render.image_size")] + [
        "render.image_size=32", "iterations=4", "val_every=4", "ckpt_every=4", "data.val_max_frames=4",
        "data.val_split=test"]  # the tiny preset simulates no validation clip
    run = train_run(tmp_path / "run", tiny_dataset_dir, None, over, resume=False, modality="both")
    models, cfg = load_run(run)
    assert set(models) == {"pos", "nrm"} and cfg.render.image_size == 32
    for m in ("pos", "nrm"):
        h = load_checkpoint(run / m, with_optim=False)[2]["history"]
        assert h[-1]["frames"] == 4 and h[-1]["baseline_mae"] > 0 and h[-1]["mae"] > 0
    assert (run / "tb" / "pos").is_dir() and (run / "tb" / "nrm").is_dir()
    # Resuming a finished run with more iterations continues it; a wrong data resolution is refused.
    train_run(run, tiny_dataset_dir, None, ["iterations=5"], resume=True, modality="pos")
    assert load_checkpoint(run / "pos", with_optim=False)[2]["step"] == 5
    with pytest.raises(SkinfreeError, match="render.image_size changed"):
        train_run(run, tiny_dataset_dir, None, ["render.image_size=64"], resume=True, modality="pos")


def test_the_base_reads_each_garments_looseness_through_subsets_and_caches(tiny_dataset_dir):
    from torch.utils.data import Subset

    from skinfree.render.image_dataset import FrameImageDataset
    from skinfree.train.data import CachedModality
    from skinfree.train.trainer import template_looseness

    ds = FrameImageDataset(tiny_dataset_dir, "train", 16)
    want = {"tshirt": False}  # the tiny preset's t-shirt is fitted, not loose
    assert template_looseness(ds) == want
    assert template_looseness(CachedModality(Subset(ds, [0, 1]), "pos")) == want
    assert template_looseness(SyntheticFrames(4, 8)) == {}  # no garment templates: none is loose


# -- the ridge base (model.base: ridge) -----------------------------------------------------------------
def test_ridge_base_fits_a_linear_map_and_is_zero_off_the_garment():
    from skinfree.model.linear_base import RidgeBase

    g = torch.Generator().manual_seed(0)
    t, shape = 40, (2, 3, 8, 8)
    body = torch.zeros(t, *shape)
    pose = torch.rand(t, 5, generator=g)  # a body image is a linear function of 5 pose numbers
    body[..., 2:6, 2:6] = (0.5 + pose @ torch.randn(5, 96, generator=g) * 0.1).view(t, 2, 3, 4, 4)
    a = torch.randn(2 * 3 * 16, 2 * 3 * 64, generator=g) * 0.05
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 1:7, 1:7] = 1
    core = body[..., 2:6, 2:6].reshape(t, -1)
    target = ((core @ a).view(t, *shape) + 0.3) * mask  # linear in the body, nonzero where there is no body
    rb = RidgeBase(components=47, lam=0.0)
    info = rb.fit("shirt", body[:30], target[:30], mask)
    pred = rb(["shirt"] * 10, body[30:])
    assert info["components"] == 29 and rb.garments == ["shirt"]
    assert (pred * (1 - mask)).abs().max() == 0  # nothing off the silhouette
    on = mask.expand_as(pred[0]) > 0
    ring = on.clone()
    ring[..., 2:6, 2:6] = False  # garment pixels with no body under them
    err = (pred - target[30:]).abs()
    assert err[:, on].mean() < 0.01 * (target[30:] - target[:30].mean(0)).abs()[:, on].mean()
    assert err[:, ring].mean() < 1e-3  # the anchors there come from the global map, not from the empty pixels
    with pytest.raises(SkinfreeError, match="not fitted for garment 'skirt'"):
        rb(["skirt"], body[:1])


def test_anchored_ridge_base_follows_the_body_pixel_and_falls_back_to_the_template_off_the_body(tmp_path):
    from skinfree.model.linear_base import RidgeBase

    g = torch.Generator().manual_seed(0)
    t, shape = 40, (2, 3, 8, 8)
    body = torch.zeros(t, *shape)
    body[..., 2:6, 2:6] = 0.3 + 0.4 * torch.rand(t, 2, 3, 4, 4, generator=g)  # no low-rank structure at all
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 1:7, 1:7] = 1
    template = torch.full(shape, 0.4) * mask
    target = (body + 0.05) * mask  # the cloth rides 0.05 off the body where the body covers the pixel
    target[..., 1:7, 1:7] = torch.where(body[..., 1:7, 1:7] > 0, target[..., 1:7, 1:7], template[..., 1:7, 1:7] + 0.1)
    plain, anchored = RidgeBase(components=8, lam=1.0), RidgeBase(components=8, lam=1.0, anchor=True, fill=False)
    plain.fit("shirt", body[:30], target[:30], mask)
    anchored.fit("shirt", body[:30], target[:30], mask, template)
    on = mask.expand_as(body[0]) > 0
    ring = on.clone()
    ring[..., 2:6, 2:6] = False  # garment pixels with no body under them: template + its mean offset
    err_a = (anchored(["shirt"] * 10, body[30:]) - target[30:]).abs()
    err_p = (plain(["shirt"] * 10, body[30:]) - target[30:]).abs()
    assert err_a[:, on].max() < 1e-4 < err_p[:, on].mean()  # a per-pixel offset, out of reach of 8 components
    assert err_a[:, ring].max() < 1e-4
    assert (anchored(["shirt"], body[:1]) * (1 - mask)).abs().max() == 0
    with pytest.raises(SkinfreeError, match="needs the template image"):
        RidgeBase(4, 1.0, anchor=True).fit("shirt", body[:30], target[:30], mask)
    state = anchored.state_dict()  # saved and loaded like the plain base
    again = RidgeBase(components=8, lam=1.0, anchor=True)
    again.prepare(state, "")
    again.load_state_dict(state)
    torch.testing.assert_close(again(["shirt"] * 10, body[30:]), anchored(["shirt"] * 10, body[30:]))
    old = {k: v for k, v in state.items() if not k.endswith("anchor_index")}  # saved before the fill
    again = RidgeBase(components=8, lam=1.0, anchor=True)
    again.prepare(old, "")
    again.load_state_dict(old)
    torch.testing.assert_close(again(["shirt"] * 10, body[30:]), anchored(["shirt"] * 10, body[30:]))


def test_anchor_gain_follows_the_body_pixel_by_a_fitted_factor():
    """A hem that moves half as far as the body pixel under it: the plain anchor follows one for one, the full
    gain (1) finds the factor, 0.5 lands half-way; where the body does not cover, the template fallback stays."""
    from skinfree.model.linear_base import RidgeBase

    g = torch.Generator().manual_seed(0)
    t, shape = 40, (2, 3, 8, 8)
    body = torch.zeros(t, *shape)
    body[..., 2:6, 2:6] = 0.3 + 0.4 * torch.rand(t, 2, 3, 4, 4, generator=g)
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 1:7, 1:7] = 1
    template = torch.full(shape, 0.4) * mask
    covered = (body.abs().amax((0, 2), keepdim=True) > 0).squeeze(0)  # (V, 1, H, W)
    target = torch.where(covered, 0.5 * body + 0.25, template + 0.1) * mask
    on = (mask > 0).expand_as(body[0]) & covered.expand_as(body[0])
    held = body[30:] + 0.2 * covered  # frames beyond the training range: the factor must extrapolate
    want = torch.where(covered, 0.5 * held + 0.25, template + 0.1) * mask
    out = {}
    for w in (0.0, 0.5, 1.0):
        rb = RidgeBase(components=2, lam=1e6, anchor=True, fill=False, anchor_gain=w)  # the anchor alone
        rb.fit("shirt", body[:30], target[:30], mask, template)
        out[w] = rb(["shirt"] * 10, held)
        off = (mask.expand_as(body[0]) > 0) & ~on
        assert (out[w] - want)[:, off].abs().max() < 1e-4  # the template fallback is untouched
        assert (out[w] * (1 - mask)).abs().max() == 0
    gap = (held - body[:30].mean(0))[:, on]  # how far the held frames lie from the training mean
    torch.testing.assert_close(out[1.0][:, on], want[:, on], atol=1e-4, rtol=0)
    torch.testing.assert_close(out[0.0][:, on] - want[:, on], 0.5 * gap, atol=1e-4, rtol=0)
    torch.testing.assert_close(out[0.5][:, on] - want[:, on], 0.25 * gap, atol=1e-4, rtol=0)
    for loose, like in ((True, 0.5), (False, 0.0)):  # loose only: a tight garment follows one for one
        rb = RidgeBase(components=2, lam=1e6, anchor=True, fill=False, anchor_gain=0.5, gain_loose_only=True)
        rb.fit("shirt", body[:30], target[:30], mask, template, loose=loose)
        torch.testing.assert_close(rb(["shirt"] * 10, held), out[like])
    with pytest.raises(SkinfreeError, match="must be in"):
        RidgeBase(2, 1.0, anchor=True, anchor_gain=1.5)
    with pytest.raises(SkinfreeError, match="base_anchor_gain must be in"):
        tiny("model.base_anchor_gain=2")


def test_filled_anchor_follows_the_nearest_body_pixel_where_the_body_does_not_cover():
    from skinfree.model.linear_base import RidgeBase, nearest_covered

    cover = torch.zeros(2, 8, 8, dtype=torch.bool)
    cover[0, 2:6, 2:6] = True
    near = nearest_covered(cover)
    assert near[0, 2, 3] == 2 * 8 + 3 and near[0, 0, 0] == 2 * 8 + 2 and near[0, 7, 4] == 5 * 8 + 4
    assert (near[1] == -1).all()  # a view without body has nothing to follow
    g = torch.Generator().manual_seed(0)
    t, shape = 40, (2, 3, 8, 8)
    body = torch.zeros(t, *shape)
    body[:, 0, :, 2:6, 2:6] = 0.3 + 0.4 * torch.rand(t, 3, 4, 4, generator=g)
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 1:7, 1:7] = 1
    template = torch.full(shape, 0.4) * mask
    src = near.view(-1)
    flat = body.permute(0, 2, 1, 3, 4).reshape(t, 3, -1)  # (t, 3, V*H*W)
    follow = flat[:, :, src.clamp(min=0)].reshape(t, 3, 2, 8, 8).permute(0, 2, 1, 3, 4)
    target = torch.where((src >= 0).view(1, 2, 1, 8, 8), follow + 0.05, template + 0.1) * mask
    filled = RidgeBase(components=8, lam=1.0, anchor=True)
    unfilled = RidgeBase(components=8, lam=1.0, anchor=True, fill=False)
    for rb in (filled, unfilled):
        rb.fit("shirt", body[:30], target[:30], mask, template)
    ring = (mask.expand_as(body[0]) > 0).clone()
    ring[0, :, 2:6, 2:6] = False
    ring[1] = False  # view 1: no body, both fall back to the template
    err_f = (filled(["shirt"] * 10, body[30:]) - target[30:]).abs()
    err_u = (unfilled(["shirt"] * 10, body[30:]) - target[30:]).abs()
    on = mask.expand_as(body[0]) > 0
    assert err_f[:, on].max() < 1e-4 < err_u[:, ring].mean()
    with pytest.raises(SkinfreeError, match="base_anchor needs model.base=ridge"):
        tiny("model.base=template", "model.base_anchor=true")


def test_kernel_ridge_base_learns_a_nonlinear_map_and_reverts_to_the_linear_one_far_away():
    from skinfree.model.linear_base import RidgeBase

    g = torch.Generator().manual_seed(0)
    t, shape = 120, (2, 3, 8, 8)
    pose = torch.rand(t, 3, generator=g) * 2 - 1
    lift = torch.randn(3, 96, generator=g)
    body = torch.zeros(t, *shape)
    body[..., 2:6, 2:6] = (0.5 + 0.1 * pose @ lift).view(t, 2, 3, 4, 4)
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 1:7, 1:7] = 1
    bend = torch.randn(1, *shape, generator=g) * 0.05  # a fold whose depth is not linear in the pose
    target = (0.4 + 0.1 * pose[:, :1, None, None, None] + bend * (3 * pose[:, :1] ** 2 - 1)
              .view(t, 1, 1, 1, 1)) * mask
    linear, kernel = RidgeBase(3, 1e-3), RidgeBase(3, 1e-3, kernel=3.0)
    for rb in (linear, kernel):
        rb.fit("shirt", body[:100], target[:100], mask)
    on = mask.expand_as(body[0]) > 0
    err = {n: float((rb(["shirt"] * 20, body[100:]) - target[100:]).abs()[:, on].mean())
           for n, rb in (("linear", linear), ("kernel", kernel))}
    assert err["kernel"] < 0.25 * err["linear"]
    low = RidgeBase(3, 1e-3, kernel=3.0, kernel_rank=2)  # the fold is one direction of the outputs
    low.fit("shirt", body[:100], target[:100], mask)
    assert low.shirt__kernel_alpha.shape == (100, 2) and low.shirt__kernel_out.shape[0] == 2
    err_low = float((low(["shirt"] * 20, body[100:]) - target[100:]).abs()[:, on].mean())
    assert err_low < 1.1 * err["kernel"] + 1e-4
    assert (kernel(["shirt"], body[:1]) * (1 - mask)).abs().max() == 0
    far = body[:1].clone()
    far[..., 2:6, 2:6] = (0.5 + 0.1 * pose[:1] * 20 @ lift).view(1, 2, 3, 4, 4)  # the Gaussian part is gone
    torch.testing.assert_close(kernel(["shirt"], far),
                               _linear_part(kernel, far), atol=1e-5, rtol=1e-4)
    state = kernel.state_dict()
    again = RidgeBase(3, 1e-3, kernel=3.0)
    again.prepare(state, "")
    again.load_state_dict(state)
    torch.testing.assert_close(again(["shirt"] * 20, body[100:]), kernel(["shirt"] * 20, body[100:]))
    with pytest.raises(SkinfreeError, match="base_kernel needs model.base=ridge"):
        tiny("model.base=template", "model.base_anchor=false", "model.base_kernel=1")
    with pytest.raises(SkinfreeError, match="base_kernel and base_kernel_rank must be >= 0"):
        tiny("model.base_kernel=-1")


def _linear_part(rb, body: torch.Tensor) -> torch.Tensor:
    """The kernel base's prediction without its Gaussian term (its linear map in the primal)."""
    x = body.reshape(len(body), -1)[:, rb.shirt__x_index]
    y = ((x - rb.shirt__mean_x) @ rb.shirt__basis) @ rb.shirt__weight + rb.shirt__mean_y
    out = torch.zeros_like(body).view(len(body), -1)
    out[:, rb.shirt__y_index] = y
    return out.view_as(body)


@pytest.mark.parametrize("anchor,kernel", [(False, 0), (True, 0), (True, 3)])
def test_ridge_base_network_starts_at_the_ridge_trains_saves_and_loads(tmp_path, anchor, kernel):
    from skinfree.model import TransferNet
    from skinfree.train.trainer import fit_ridge_base

    cfg = tiny("model.base=ridge", "model.base_components=8", "iterations=30", "val_every=15", "ckpt_every=30",
               "optim.lr=3e-3", f"model.base_anchor={str(anchor).lower()}", f"model.base_kernel={kernel}")
    garments = ("shirt", "skirt")
    tr = SyntheticFrames(48, 16, templates=garments)
    va = SyntheticFrames(16, 16, templates=garments, seed=1)
    net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False)
    fit_ridge_base(net, tr, "pos", quiet=True)
    batch = collate([va[i] for i in range(6)])
    hist = batch["body_pos_history"]  # the CPU config's base looks back (used where it has a kernel)
    untrained = predict_views(net, batch["template_pos"], batch["body_pos"], names=batch["template"], history=hist)
    torch.testing.assert_close(untrained, net.ridge(batch["template"], batch["body_pos"], hist))  # decoder starts at 0
    with pytest.raises(SkinfreeError, match="garment name of every frame"):
        predict_views(net, batch["template_pos"], batch["body_pos"])

    run = train(cfg, tr, va, tmp_path / "run", modality="pos", quiet=True)
    models, saved = load_run(run)
    assert saved.model.base == "ridge" and models["pos"].ridge.garments == list(garments)
    assert saved.model.base_anchor == anchor and models["pos"].ridge.anchor == anchor
    assert saved.model.base_kernel == kernel and hasattr(models["pos"].ridge, "shirt__kernel_alpha") == (kernel > 0)
    fit_ridge_base(net, tr, "nrm", quiet=True)  # normals keep the plain ridge
    assert not net.ridge.anchor and not any("anchor" in k for k, _ in net.ridge.named_buffers())
    hist = load_checkpoint(run / "pos", with_optim=False)[2]["history"]
    assert hist[-1]["mae"] < hist[-1]["baseline_mae"]
    out = TransferPredictor(models, saved).predict_batch(batch)["pos"]
    direct = predict_views(models["pos"], batch["template_pos"], batch["body_pos"], names=batch["template"],
                           history=batch["body_pos_history"])
    assert torch.allclose(out, direct, atol=1e-5)
    with pytest.raises(SkinfreeError, match="base"):
        tiny("model.base=pca")


def _swinging_body(pose: torch.Tensor, g: torch.Generator):
    """Body images (T, 2, 3, 8, 8) of a 1-D pose (T,), the garment mask, the pose's change over 2 frames (T,)
    and the body images 2 frames before (T, 1, 2, 3, 8, 8)."""
    t = len(pose)
    lift = torch.randn(1, 96, generator=g)
    body = torch.zeros(t, 2, 3, 8, 8)
    body[..., 2:6, 2:6] = (0.5 + 0.1 * pose[:, None] @ lift).view(t, 2, 3, 4, 4)
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 1:7, 1:7] = 1
    before = (torch.arange(t) - 2).clamp(min=0)
    return body, mask, pose - pose[before], body[before][:, None]


def test_kernel_base_with_history_tells_a_swing_from_a_pose():
    # the garment lags behind the body: at one pose it hangs differently while the body moves up or down
    from skinfree.model.linear_base import RidgeBase

    g = torch.Generator().manual_seed(0)
    t = 200
    pose = torch.sin(torch.cumsum(0.05 + 0.1 * torch.rand(t, generator=g), 0))
    body, mask, vel, history = _swinging_body(pose, g)
    swing = torch.randn(1, *body.shape[1:], generator=g) * 0.05
    target = (0.4 + 0.1 * pose.view(t, 1, 1, 1, 1) + swing * torch.tanh(10 * vel).view(t, 1, 1, 1, 1)) * mask
    now, hist = RidgeBase(3, 1e-3, kernel=3.0), RidgeBase(3, 1e-3, kernel=3.0, history=(2,))
    now.fit("shirt", body[:150], target[:150], mask)
    hist.fit("shirt", body[:150], target[:150], mask, history=history[:150])
    on = mask.expand_as(body[0]) > 0
    e_now = float((now(["shirt"] * 50, body[150:]) - target[150:]).abs()[:, on].mean())
    e_hist = float((hist(["shirt"] * 50, body[150:], history[150:]) - target[150:]).abs()[:, on].mean())
    assert e_hist < 0.5 * e_now
    assert hist.lags("shirt") == (2,) and now.lags("shirt") == () and hist.shirt__kernel_points.shape == (150, 6)
    with pytest.raises(SkinfreeError, match="2 frames before each frame"):
        hist(["shirt"], body[:1])
    with pytest.raises(SkinfreeError, match="must be"):
        hist(["shirt"], body[:1], history[:1, :, :1])
    with pytest.raises(SkinfreeError, match="2 frames before each frame"):
        RidgeBase(3, 1e-3, kernel=3.0, history=(2,)).fit("shirt", body[:150], target[:150], mask)
    state = hist.state_dict()
    again = RidgeBase(3, 1e-3, kernel=3.0)  # the lags come with the weights
    again.prepare(state, "")
    again.load_state_dict(state)
    torch.testing.assert_close(again(["shirt"] * 50, body[150:], history[150:]),
                               hist(["shirt"] * 50, body[150:], history[150:]))
    assert RidgeBase(3, 1e-3, history=(2,)).uses_history() is False  # no kernel: nothing looks back
    inert = tiny("model.base=ridge", "model.base_kernel=0", "model.base_history=[3]")  # nothing to look back with
    assert inert.model.history_lags() == [] and tiny("model.base=ridge", "model.base_kernel=1",
                                                     "model.base_history=[3]").model.history_lags() == [3]
    for bad, why in ((["model.base_kernel=1", "model.base_history=[0]"], "distinct lags >= 1"),
                     (["model.base_kernel=1", "model.base_history=[3, 3]"], "distinct lags >= 1")):
        with pytest.raises(SkinfreeError, match=why):
            tiny("model.base=ridge", *bad)


@pytest.mark.slow
def test_a_run_with_history_predicts_clips_the_same_in_any_batch_size(tiny_dataset_dir, tmp_path):
    from skinfree.data.dataset import GarmentDataset
    from skinfree.fusion.predict import GarmentPredictor
    from skinfree.render.image_dataset import FrameImageDataset
    from skinfree.train import train_run

    ds = FrameImageDataset(tiny_dataset_dir, "train", 16, history=(1, 3))
    item, first = ds[5], ds.index[5]
    assert item["body_pos_history"].shape == (2, *item["body_pos"].shape)
    cid, k = first
    torch.testing.assert_close(item["body_pos_history"][1], ds.frame(cid, k - 3)["body_pos"])
    torch.testing.assert_close(ds.frame(cid, 0)["body_pos_history"][1], ds.frame(cid, 0)["body_pos"])
    over = TINY + ["iterations=2", "val_every=2", "ckpt_every=2", "data.val_max_frames=4", "model.base=ridge",
                   "model.base_components=4", "model.base_anchor=true", "model.base_kernel=3",
                   "model.base_history=[1, 3]"]
    run = train_run(tmp_path / "run", tiny_dataset_dir, None, over, resume=False, modality="both")
    gp = GarmentPredictor(run, tiny_dataset_dir)
    tpl = gp.templates[0]
    assert gp.lags(tpl) == (1, 3) and gp.net.lags(tpl, "nrm") == ()  # positions only
    clip = GarmentDataset(tiny_dataset_dir).load_clip(GarmentDataset(tiny_dataset_dir).clip_ids(split="test")[0])
    whole = gp.predict(tpl, clip.motion.poses, clip.motion.root_translation, batch_size=64).vertices
    pieces = gp.predict(tpl, clip.motion.poses, clip.motion.root_translation, batch_size=3).vertices
    np.testing.assert_allclose(pieces, whole, atol=1e-5)
    # bf16 networks over the fp32 base, end to end: within a millimetre of fp32
    half = GarmentPredictor(run, tiny_dataset_dir, precision="bf16")
    assert half.net.precision == "bf16"
    lowp = half.predict(tpl, clip.motion.poses, clip.motion.root_translation, batch_size=64).vertices
    assert np.sqrt(((lowp - whole) ** 2).sum(-1).mean(-1)).max() < 1e-3


def test_a_dataset_without_earlier_frames_is_one_line_for_a_base_that_looks_back(tmp_path):
    # a user's own dataset may lack body_pos_history: the CPU default's base needs it, and says how to do without
    cfg = tiny("iterations=1", "val_every=1", "ckpt_every=1")
    with pytest.raises(SkinfreeError, match=r"set model.base_history=\[\] to use the current frame only"):
        train(cfg, SyntheticFrames(8, 16, history=()), None, tmp_path / "a", modality="pos", quiet=True)
    run = train(tiny("iterations=1", "val_every=1", "ckpt_every=1", "model.base_history=[]"),
                SyntheticFrames(8, 16, history=()), None, tmp_path / "b", modality="pos", quiet=True)
    assert load_run(run)[0]["pos"].ridge.lags("shirt") == ()


def test_garment_bone_weight_keeps_the_base_off_body_pixels_the_garment_does_not_follow():
    """Pixels of weight 0 cannot move the base's output; weight 1 everywhere is the unweighted base; the base
    asks for the weight it needs and checks its shape."""
    from skinfree.model.linear_base import RidgeBase

    g = torch.Generator().manual_seed(0)
    t, shape = 40, (2, 3, 8, 8)
    body = torch.zeros(t, *shape)
    body[..., 1:7, 1:7] = 0.3 + 0.4 * torch.rand(t, 2, 3, 6, 6, generator=g)
    mask = torch.zeros(2, 1, 8, 8)
    mask[..., 2:6, 2:6] = 1
    target = (0.5 * body + 0.1 * body.flip(-1)) * mask
    template = torch.full(shape, 0.4) * mask
    weight = torch.ones(2, 1, 8, 8)
    weight[..., :, 5:] = 0  # say a forearm: the garment has no skinning on it
    held = body[30:].clone()
    moved = held.clone()
    moved[..., 1:7, 5:7] = moved[..., 1:7, 5:7].flip(0)  # other frames' forearms
    outs = {}
    for name, w, kernel in (("none", None, 0.0), ("ones", torch.ones(2, 1, 8, 8), 0.0), ("bones", weight, 0.0),
                            ("bones_kernel", weight, 3.0)):
        rb = RidgeBase(components=6, lam=1e-3, anchor=True, kernel=kernel, garment_bones=w is not None)
        rb.fit("shirt", body[:30], target[:30], mask, template, body_weight=w)
        outs[name] = (rb(["shirt"] * 10, held), rb(["shirt"] * 10, moved))
    torch.testing.assert_close(outs["ones"][0], outs["none"][0], atol=1e-5, rtol=0)
    assert (outs["none"][0] - outs["none"][1]).abs().max() > 1e-3  # unweighted, the forearm steers it
    # weighted, it cannot, except through the anchor of the garment pixels whose nearest body pixel is there
    anchored_there = torch.zeros(2, 3, 8, 8, dtype=torch.bool)
    anchored_there[..., 2:6, 5:6] = True
    for name in ("bones", "bones_kernel"):
        a, b = outs[name]
        assert (a - b)[:, ~anchored_there].abs().max() < 1e-5
    with pytest.raises(SkinfreeError, match="needs their weight image"):
        RidgeBase(components=6, lam=1e-3, garment_bones=True).fit("shirt", body[:30], target[:30], mask)
    with pytest.raises(SkinfreeError, match="body pixel weight"):
        RidgeBase(components=6, lam=1e-3).fit("shirt", body[:30], target[:30], mask, body_weight=weight[:1])
    # the template base has no components to weigh: the switch is inert there, not an error
    assert tiny("model.base=template", "model.base_anchor=false", "model.base_kernel=0",
                "model.base_garment_bones=true").model.base_garment_bones
    rb = RidgeBase.from_config(tiny("model.base=ridge", "model.base_garment_bones=true").model)
    assert rb.garment_bones and not rb.for_modality("nrm").garment_bones  # positions only


def test_a_run_on_the_garments_bones_trains_and_its_weight_image_is_the_garments_skinning(tiny_dataset_dir, tmp_path):
    from skinfree.body.skinning import garment_bones, nearest_skinning_weights
    from skinfree.render.image_dataset import RenderCache
    from skinfree.train import train_run

    cache = RenderCache(tiny_dataset_dir, image_size=16)
    tpl = cache.dataset.template_names[0]
    shape = np.asarray(next(iter(cache.dataset.manifest["body_shapes"].values())), np.float32)
    w = cache.garment_bone_weight(tpl, shape)
    body_mask = cache.body_renderer(tpl, shape).mask
    assert w.shape == body_mask.shape and float(w.min()) >= 0 and float(w.max()) <= 1
    assert float(w[body_mask < 0.5].abs().max()) == 0  # nothing off the body
    assert float(w[body_mask > 0.5].max()) > 0.99  # the torso under the shirt
    # the shirt's bones, by its own nearest-vertex skinning: a bone that carries none of it weighs nothing
    body = cache.body
    gw = nearest_skinning_weights(cache.template_vertices(tpl), cache.rest_body(shape), body.skinning_weights)
    bones = set(garment_bones(gw, body.bone_parents).tolist())
    other = [j for j in range(len(body.bone_names)) if j not in bones]
    only_other = torch.zeros(body.num_vertices, 1)
    only_other[body.skinning_weights[:, other].sum(1) > 0.999] = 1  # vertices skinned wholly to other bones
    with torch.no_grad():
        theirs = cache.body_renderer(tpl, shape)(only_other)[0] > 0.999
    assert bool(theirs.any()) and float(w[theirs].max()) < 1e-3
    over = TINY + ["iterations=2", "val_every=2", "ckpt_every=2", "data.val_max_frames=4", "model.base=ridge",
                   "model.base_components=4", "model.base_anchor=true", "model.base_garment_bones=true"]
    run = train_run(tmp_path / "run", tiny_dataset_dir, None, over, resume=False, modality="pos")
    models, saved = load_run(run)
    assert saved.model.base_garment_bones and models["pos"].ridge.garments == [tpl]
