"""Fusion on a small synthetic tube garment around a capsule "body" (fast; the real-data oracle tests are in
test_fusion_oracle.py)."""

import math

import numpy as np
import pytest
import torch
import trimesh

from skinfree.errors import SkinfreeError
from skinfree.eval.metrics import rmse
from skinfree.fusion import FusionConfig, Fuser, fuse
from skinfree.fusion import losses as L
from skinfree.fusion.fuse import DEFAULT_PRESET, PRESETS
from skinfree.fusion.synthetic import add_wrinkles, oracle_images
from skinfree.garments.fitting import ring_grid_faces
from skinfree.geometry.mesh import vertex_normals
from skinfree.render.cameras import front_back_cameras
from skinfree.render.raster import rasterize_template
from skinfree.render.renderer import AttributeRenderer

torch.set_num_threads(1)

N_AROUND, N_RINGS, RADIUS, HEIGHT = 40, 16, 0.15, 0.4


def _tube():
    k = np.arange(N_AROUND) * 2 * math.pi / N_AROUND
    rings = [np.stack([RADIUS * np.cos(k), RADIUS * np.sin(k), np.full(N_AROUND, z)], 1)
             for z in np.linspace(0, HEIGHT, N_RINGS)]
    v = np.concatenate(rings).astype(np.float32)
    f = ring_grid_faces(N_AROUND, N_RINGS)
    n = vertex_normals(torch.from_numpy(v), torch.from_numpy(f))
    if float((n[:, :2] * torch.from_numpy(v[:, :2])).sum()) < 0:  # make normals point outward
        f = f[:, [0, 2, 1]]
    return v, f


def _deform(v: torch.Tensor, bend: float, seed: int) -> torch.Tensor:
    """A smooth bend of the tube plus small folds, per frame."""
    z = v[:, 2]
    out = v.clone()
    out[:, 0] += bend * (z / HEIGHT) ** 2
    out[:, 1] += 0.3 * bend * torch.sin(math.pi * z / HEIGHT)
    return out


@pytest.fixture(scope="module")
def setup():
    v, f = _tube()
    raster = rasterize_template(v, f, front_back_cameras(v, 96))
    renderer = AttributeRenderer(raster)
    vt = torch.from_numpy(v)
    gt = torch.stack([_deform(vt, b, i) for i, b in enumerate([0.0, 0.02, 0.04])])
    gt = add_wrinkles(gt, f, amplitude=0.003, wavelength=0.1, seed=3)
    pos, nrm = oracle_images(renderer, gt, f)
    body = trimesh.creation.capsule(height=HEIGHT, radius=RADIUS - 0.07, count=[24, 24])
    body.apply_translation([0, 0, HEIGHT / 2])
    bv = torch.tensor(np.asarray(body.vertices), dtype=torch.float32)[None].repeat(3, 1, 1)
    return dict(v=v, f=f, raster=raster, renderer=renderer, gt=gt, pos=pos, nrm=nrm, bv=bv, bf=np.asarray(body.faces))


def _cfg(**kw):
    kw.setdefault("init_steps", 30)
    kw.setdefault("fusion_steps", 30)
    return FusionConfig(**kw)


# -- losses ---------------------------------------------------------------------------------------------
def test_losses_hand_computed():
    v = torch.tensor([[[0.0, 0, 0], [2, 0, 0], [2, 1, 0]]])
    e = torch.tensor([[0, 1], [1, 2]])
    rest = torch.tensor([1.0, 1.0])
    # lengths (2, 1) against (1, 1): mean of (1^2, 0) = 0.5
    assert L.edge_loss(v, e, rest).item() == pytest.approx(0.5, rel=1e-5)
    t = torch.zeros_like(v)
    assert L.displacement_loss(v, t).item() == pytest.approx(0 + 4 + 5)
    assert L.displacement_loss(v, t, torch.tensor([0.0, 0.0, 1.0])).item() == pytest.approx(5)
    n = torch.tensor([[[0.0, 0, 1], [0, 0, 1], [1, 0, 0]]])
    # (1 - 1) and (1 - 0) over two edges
    assert L.normal_consistency_loss(n, e).item() == pytest.approx(0.5)
    assert L.collision_loss(torch.tensor([[0.01, -0.002, -0.004, 0.5]])).item() == pytest.approx(0.0015)
    r = torch.zeros(1, 1, 3, 1, 2)
    r[0, 0, 2] = 2.0  # rendered (0, 0, 2) normalises to (0, 0, 1)
    tgt = torch.zeros_like(r)
    tgt[0, 0, 0, 0, 0] = 1.0  # pixel 0 target (1, 0, 0): L1 distance 2
    tgt[0, 0, 2, 0, 1] = 1.0  # pixel 1 matches
    mask = torch.ones(1, 1, 1, 2)
    assert L.normal_render_loss(r, tgt, mask).item() == pytest.approx(1.0, rel=1e-5)


# -- initialisation ------------------------------------------------------------------------------------
def test_rigid_translation_is_recovered_exactly_by_init(setup):
    s = setup
    gt = torch.from_numpy(s["v"])[None] + torch.tensor([0.01, -0.02, 0.03])
    pos, _ = oracle_images(s["renderer"], gt, s["f"])
    res = fuse(s["v"], s["f"], s["raster"], pos, None, config=FusionConfig.preset("init"))
    # visible vertices by the least-squares readout, hidden ones by interpolated displacements
    assert (~res.visible).any()
    assert float((res.vertices - gt).abs().max()) < 2e-4


def test_lsq_readout_beats_single_pixel(setup):
    s = setup
    lsq = fuse(s["v"], s["f"], s["raster"], s["pos"], None, config=FusionConfig.preset("init"))
    pix = fuse(s["v"], s["f"], s["raster"], s["pos"], None, config=FusionConfig.preset("init", readout="pixel"))
    vis = lsq.visible
    e_lsq = rmse(lsq.vertices[:, vis], s["gt"][:, vis])
    e_pix = rmse(pix.vertices[:, vis], s["gt"][:, vis])
    assert (e_lsq < 0.5 * e_pix).all(), (e_lsq, e_pix)


# -- stages, batching ---------------------------------------------------------------------------------
def test_presets_run_the_stages_they_name(setup):
    s = setup
    want = {"init": ["init"], "init+Le": ["init", "edge_init"], "init+Le+Lr": ["init", "edge_init", "normal"],
            "full": ["init", "edge_init", "normal"], "fast": ["init", "collision"]}
    for name in PRESETS:
        cfg = FusionConfig.preset(name, init_steps=3, fusion_steps=3)
        res = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], cfg)
        assert list(res.stages) == want[name]
        assert torch.isfinite(res.vertices).all() and res.ok
        if name == "init+Le+Lr":
            assert set(res.diagnostics["normal"]["first"]) == {"L_r"}
        if name == "full":
            assert set(res.diagnostics["normal"]["first"]) == {"L_r", "L_rn", "L_e", "L_rv", "L_c"}


def test_ablation_presets_equal_the_stages_of_a_full_run(setup):
    s = setup
    full = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], _cfg())
    for preset, stage in (("init", "init"), ("init+Le", "edge_init")):
        part = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], _cfg(**PRESETS[preset]))
        torch.testing.assert_close(part.vertices, full.stages[stage], atol=1e-6, rtol=0)


def test_full_fusion_is_accurate_on_oracle_images(setup):
    s = setup
    res = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], FusionConfig(), "skirt")
    e = rmse(res.vertices, s["gt"])
    assert (e < 2.0).all(), e
    assert res.ok


def test_batched_equals_unbatched(setup):
    s = setup
    fu = Fuser(s["v"], s["f"], s["raster"], "tshirt", _cfg())
    batched = fu(s["pos"], s["nrm"], s["bv"], s["bf"]).vertices
    for b in range(3):
        single = fu(s["pos"][b:b + 1], s["nrm"][b:b + 1], s["bv"][b:b + 1], s["bf"]).vertices
        torch.testing.assert_close(single[0], batched[b], atol=2e-6, rtol=0)


def test_lambda_rn_defaults_by_garment_type():
    assert FusionConfig().lambda_rn_for("tshirt") == 0.001
    assert FusionConfig().lambda_rn_for("pants") == 0.01
    assert FusionConfig().lambda_rn_for("skirt") == 0.01
    assert FusionConfig(lambda_rn=0.5).lambda_rn_for("tshirt") == 0.5


# -- bad input and failures ----------------------------------------------------------------------------
def test_fusion_settings_from_a_preset_a_yaml_file_and_overrides(tmp_path):
    for name in PRESETS:
        assert FusionConfig.from_spec(name) == FusionConfig.preset(name)
    assert FusionConfig.from_spec(None) == FusionConfig.preset(DEFAULT_PRESET) == FusionConfig.preset("fast")
    c = FusionConfig.from_spec("fast", ["fusion.lambda_e=50", "lambda_rn=0.02"])
    assert (c.mode, c.lambda_e, c.lambda_rn) == ("fast", 50.0, 0.02)
    f = tmp_path / "fusion.yaml"
    f.write_text("fusion:\n  lambda_c: 10\n  mode: fast\n")
    c = FusionConfig.from_spec(f, ["fusion.lr=0.002"])
    assert (c.lambda_c, c.mode, c.lr) == (10.0, "fast", 0.002)
    f.write_text("lambda_c: 20\n")
    assert (FusionConfig.from_spec(f).lambda_c, FusionConfig.from_spec(f).mode) == (20.0, DEFAULT_PRESET)
    for spec, over, why in (("nope", [], "neither a preset"), ("full", ["fusion.nope=1"], "nope"),
                            ("full", ["fusion.lambda_e=-1"], "lambda_e")):
        with pytest.raises(SkinfreeError, match=why):
            FusionConfig.from_spec(spec, over)
    from skinfree.cli.common import fusion_settings  # predict / evaluate: --set takes fusion settings only

    assert fusion_settings(["fusion.lambda_e=5"]) == ["fusion.lambda_e=5"] and fusion_settings(None) == []
    with pytest.raises(SkinfreeError, match="only fusion settings"):
        fusion_settings(["iterations=5"])


def test_bad_input_is_a_clear_error(setup):
    s = setup
    fu = Fuser(s["v"], s["f"], s["raster"], "custom", _cfg())
    with pytest.raises(SkinfreeError, match="for this garment's raster"):
        fu(s["pos"][..., :64, :64], s["nrm"][..., :64, :64])
    nan = s["pos"].clone()
    nan[2, 0, 1, 40, 40] = float("nan")
    with pytest.raises(SkinfreeError, match=r"frame\(s\) \[2\]"):
        fu(nan, s["nrm"])
    with pytest.raises(SkinfreeError, match="needs normal images"):
        fu(s["pos"], None)
    with pytest.raises(SkinfreeError, match="posed body"):
        fu(s["pos"], s["nrm"], s["bv"][:2], s["bf"])
    with pytest.raises(SkinfreeError, match="another garment"):
        Fuser(s["v"][:-5], s["f"][:-40], s["raster"])
    with pytest.raises(SkinfreeError, match="preset"):
        FusionConfig.preset("everything")
    with pytest.raises(SkinfreeError, match="lr"):
        FusionConfig(lr=0)
    with pytest.raises(SkinfreeError, match="init_steps"):
        FusionConfig(init_steps=-1)


def test_a_frame_going_non_finite_is_stopped_and_reported(setup, monkeypatch):
    s = setup
    fu = Fuser(s["v"], s["f"], s["raster"], "custom", _cfg(use_collision=False))
    clean = fu(s["pos"], s["nrm"])
    calls = {"n": 0}
    orig = Fuser._normal_render_loss

    def flaky(self, normals, target):
        out = orig(self, normals, target)
        calls["n"] += 1
        if calls["n"] == 5:  # frame 1 blows up at the 5th normal-fusion step
            out = out.clone()
            out[1] = float("nan")
        return out

    monkeypatch.setattr(Fuser, "_normal_render_loss", flaky)
    res = fu(s["pos"], s["nrm"])
    assert list(res.failed_frames) == [1]
    assert "normal step 4" in res.failed_frames[1]
    assert torch.isfinite(res.vertices).all()
    # the other frames finished exactly as without the failure
    torch.testing.assert_close(res.vertices[[0, 2]], clean.vertices[[0, 2]], atol=2e-6, rtol=0)
    # the failed frame keeps its last finite state (after 4 normal steps), close to where it started
    assert float((res.vertices[1] - res.stages["edge_init"][1]).norm(dim=-1).max()) < 0.01


def test_fast_pixel_normal_loss_matches_the_image_loss():
    rng = torch.Generator().manual_seed(0)
    rend = torch.randn(2, 2, 3, 5, 4, generator=rng)
    tgt = torch.nn.functional.normalize(torch.randn(2, 2, 3, 5, 4, generator=rng), dim=2)
    mask = torch.ones(2, 1, 5, 4)
    ref_in = rend.clone().requires_grad_(True)
    ref = L.normal_render_loss(ref_in, tgt, mask)
    (ref * torch.tensor([1.0, 3.0])).sum().backward()
    flat = lambda x: x.permute(1, 3, 4, 0, 2).reshape(-1, 2, 3)  # (V*H*W, B, 3)
    fast_in = flat(rend).clone().requires_grad_(True)
    fast = L.normal_pixel_loss(fast_in, flat(tgt))
    (fast * torch.tensor([1.0, 3.0])).sum().backward()
    torch.testing.assert_close(fast, ref)
    torch.testing.assert_close(fast_in.grad, flat(ref_in.grad))


# -- fast mode (sparse linear solves) ---------------------------------------------------------------------
def test_fast_mode_inverts_exact_images_at_least_as_well_as_the_paper_mode(setup):
    s = setup
    fast = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], FusionConfig.preset("fast"), "skirt")
    paper = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], FusionConfig(), "skirt")
    assert fast.ok and set(fast.stages) == {"init", "collision"}
    e_fast, e_paper = rmse(fast.vertices, s["gt"]), rmse(paper.vertices, s["gt"])
    print(f"fast {e_fast} mm, paper {e_paper} mm")
    assert (e_fast < 1.2).all() and (e_fast <= e_paper).all(), (e_fast, e_paper)


def test_fast_mode_smoothness_trades_noise_for_detail(setup):
    """Noisy images: more smoothing removes more of the noise; on exact images it costs detail."""
    s = setup
    g = torch.Generator().manual_seed(0)
    noisy = s["pos"] + 0.004 * torch.randn(s["pos"].shape, generator=g) * s["renderer"].mask[None]
    err = {}
    for smooth in (1e-4, 0.3):
        fu = Fuser(s["v"], s["f"], s["raster"], "skirt", FusionConfig(mode="fast", smooth=smooth))
        err[smooth] = (rmse(fu(noisy).vertices, s["gt"]).mean(), rmse(fu(s["pos"]).vertices, s["gt"]).mean())
    print(err)
    assert err[0.3][0] < 0.8 * err[1e-4][0]  # noise
    assert err[1e-4][1] < err[0.3][1]  # detail


def test_fast_mode_projects_out_of_the_body(setup):
    s = setup
    inner = s["gt"].clone()
    inner[..., :2] *= 0.4  # the tube sinks inside the capsule (radius 0.08 of the tube's 0.15)
    pos, _ = oracle_images(s["renderer"], inner, s["f"])
    cfg = FusionConfig(mode="fast", contact_eps=0.003)
    res = Fuser(s["v"], s["f"], s["raster"], "skirt", cfg)(pos, None, s["bv"], s["bf"])
    from skinfree.eval.metrics import penetration

    before = penetration(inner, s["bv"], s["bf"]).fraction
    after = penetration(res.vertices, s["bv"], s["bf"]).fraction
    print(f"inside: {before} -> {after}")
    assert (before > 0.3).all() and (after <= 0.005).all()
    assert res.diagnostics["collision_projection"]["moved_pct"] > 30


def test_fast_mode_batched_equals_unbatched_and_reuses_the_body_sdf(setup):
    s = setup
    fu = Fuser(s["v"], s["f"], s["raster"], "skirt", FusionConfig(mode="fast"))
    batched = fu(s["pos"], s["nrm"], s["bv"], s["bf"]).vertices
    sdf = fu._sdf
    again = fu(s["pos"], s["nrm"], s["bv"], s["bf"]).vertices
    assert fu._sdf is sdf  # refitted, not rebuilt
    torch.testing.assert_close(again, batched)
    for b in range(3):
        single = fu(s["pos"][b:b + 1], None, s["bv"][b:b + 1], s["bf"]).vertices
        torch.testing.assert_close(single[0], batched[b], atol=1e-5, rtol=0)


@pytest.mark.parametrize("bad", [dict(mode="adam"), dict(smooth=-1.0), dict(smooth_order="cubic"),
                                 dict(contact_eps=float("nan")), dict(refine_steps=-2)])
def test_fast_mode_settings_are_checked(bad):
    with pytest.raises(SkinfreeError):
        FusionConfig(**bad)


def test_fast_mode_options_linear_normals_and_adam_refinement(setup):
    s = setup
    base = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], None, None, FusionConfig(mode="fast"), "skirt")
    both = FusionConfig(mode="fast", normal_weight=1.0, refine_steps=3)
    res = fuse(s["v"], s["f"], s["raster"], s["pos"], s["nrm"], s["bv"], s["bf"], both, "skirt")
    assert list(res.stages) == ["init", "linear_normal", "normal", "collision"] and res.ok
    assert res.diagnostics["linear_normal"]["edges"] > 0 and res.diagnostics["normal"]["steps"] == 3
    e_base, e = rmse(base.vertices, s["gt"]).mean(), rmse(res.vertices, s["gt"]).mean()
    print(f"positions only {e_base:.2f} mm, + linear normals + 3 Adam steps {e:.2f} mm")
    assert e < 1.5 * e_base + 0.5
    with pytest.raises(SkinfreeError, match="normal images"):
        fuse(s["v"], s["f"], s["raster"], s["pos"], None, None, None, both, "skirt")
