"""Oracle tests on a real simulated frame: fusion fed with images rendered from the ground-truth garment
(a perfect transfer network) must recover it. Uses the test run's simulated `tiny` dataset (conftest)."""

import numpy as np
import pytest
import scipy.sparse as sp
import torch

from skinfree.eval.metrics import penetration, rmse
from skinfree.fusion import FusionConfig, Fuser
from skinfree.fusion.synthetic import oracle_images
from skinfree.geometry.frames import to_body_frame
from skinfree.geometry.mesh import vertex_normals
from skinfree.render.cameras import front_back_cameras
from skinfree.render.raster import rasterize_template

pytestmark = pytest.mark.slow
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def sim_frame(tiny_dataset, body):
    """The last frame of the tiny preset's held-out arm-raise clip, in the normalised body frame."""
    ds = tiny_dataset
    (cid,) = ds.clip_ids(split="test")
    clip = ds.load_clip(cid)
    tmpl = ds.template(clip.template)
    bo = ds.pose_body(clip)
    t = [clip.num_frames - 1]
    gv = to_body_frame(torch.from_numpy(clip.garment_vertices), bo.root_transform)[t]
    bv = to_body_frame(bo.vertices, bo.root_transform)[t]
    raster = rasterize_template(tmpl.vertices, tmpl.faces, front_back_cameras(tmpl.vertices, 256))
    return dict(tmpl=tmpl, gt=gv, body=bv, body_faces=body.faces, raster=raster)


def _fuser(s, **cfg):
    return Fuser(s["tmpl"].vertices, s["tmpl"].faces, s["raster"], s["tmpl"].garment_type, FusionConfig(**cfg))


def _errors(res, gt):
    vis = res.visible
    v = res.vertices
    return rmse(v, gt)[0], rmse(v[:, vis], gt[:, vis])[0], rmse(v[:, ~vis], gt[:, ~vis])[0]


def test_oracle_recovers_a_simulated_frame(sim_frame):
    s = sim_frame
    fu = _fuser(s)
    pos, nrm = oracle_images(fu.renderer, s["gt"], s["tmpl"].faces)
    res = fu(pos, nrm, s["body"], s["body_faces"])
    assert res.ok
    total, vis, hidden = _errors(res, s["gt"])
    print(f"oracle RMSE {total:.2f} mm (visible {vis:.2f}, hidden {hidden:.2f}; "
          f"{int((~res.visible).sum())} of {len(res.visible)} vertices hidden)")
    assert (~res.visible).sum() > 0
    assert total <= 2.0, (total, vis, hidden)
    assert hidden <= 4.0, (total, vis, hidden)
    assert penetration(res.vertices, s["body"], s["body_faces"]).fraction[0] <= 0.005


def test_paper_readout_oracle_and_the_normal_stage_contribution(sim_frame):
    """With the paper's readout (each visible vertex interpolated at its own pixels), the init misses what lies
    between pixel centres; normal fusion must improve on it and still reach the 2 mm oracle bound."""
    s = sim_frame
    fu = _fuser(s, readout="pixel")
    pos, nrm = oracle_images(fu.renderer, s["gt"], s["tmpl"].faces)
    res = fu(pos, nrm, s["body"], s["body_faces"])
    e_init = rmse(res.stages["init"], s["gt"])[0]
    total, vis, hidden = _errors(res, s["gt"])
    print(f"paper readout: init {e_init:.2f} mm -> full {total:.2f} mm (visible {vis:.2f}, hidden {hidden:.2f})")
    assert total <= 2.0
    assert total < 0.85 * e_init


def _taubin(x: np.ndarray, edges: np.ndarray, iterations: int = 10) -> np.ndarray:
    n = len(x)
    a = sp.coo_matrix((np.ones(2 * len(edges)), (np.r_[edges[:, 0], edges[:, 1]], np.r_[edges[:, 1], edges[:, 0]])),
                      shape=(n, n)).tocsr()
    w = sp.diags(1 / np.asarray(a.sum(1)).ravel()) @ a
    for _ in range(iterations):
        x = x + 0.5 * (w @ x - x)
        x = x - 0.53 * (w @ x - x)
    return x


def test_normal_fusion_restores_detail_the_positions_lost(sim_frame):
    """Over-smoothed position images (what a position network tends to give) + exact normals: the normal
    stage must bring back what the position readout alone cannot (paper Table 4: init > full)."""
    s = sim_frame
    fu = _fuser(s)
    smooth = _taubin(s["gt"][0].double().numpy(), s["tmpl"].edges(), 40).astype(np.float32)
    pos, _ = oracle_images(fu.renderer, torch.from_numpy(smooth)[None], s["tmpl"].faces)
    _, nrm = oracle_images(fu.renderer, s["gt"], s["tmpl"].faces)
    res = fu(pos, nrm, s["body"], s["body_faces"])
    e_init = rmse(res.stages["init"], s["gt"])[0]
    e_le = rmse(res.stages["edge_init"], s["gt"])[0]
    e_full = rmse(res.vertices, s["gt"])[0]
    print(f"smoothed positions: init {e_init:.2f} mm, init+Le {e_le:.2f} mm, full {e_full:.2f} mm")
    assert e_full < 0.85 * e_init
    assert e_full < 0.85 * e_le


def test_collision_loss_pushes_the_garment_out_of_the_body(sim_frame):
    s = sim_frame
    gt = s["gt"]
    n = vertex_normals(gt, torch.from_numpy(s["tmpl"].faces))
    front = (gt[..., 1] < gt[..., 1].median()).to(gt.dtype)[..., None]
    pushed = gt - 0.015 * n * front  # the front half sinks 15 mm into the body
    before = penetration(pushed, s["body"], s["body_faces"]).fraction[0]
    fu_on = _fuser(s)
    pos, nrm = oracle_images(fu_on.renderer, pushed, s["tmpl"].faces)
    on = penetration(fu_on(pos, nrm, s["body"], s["body_faces"]).vertices, s["body"], s["body_faces"]).fraction[0]
    off_res = _fuser(s, use_collision=False)(pos, nrm, s["body"], s["body_faces"])
    off = penetration(off_res.vertices, s["body"], s["body_faces"]).fraction[0]
    print(f"inside the body: pushed {before:.1%}, fused without L_c {off:.1%}, with L_c {on:.2%}")
    assert before > 0.2 and off > 0.2
    assert on <= 0.005


def test_fast_mode_agrees_with_the_paper_mode_on_a_simulated_clip(tiny_dataset, body):
    """The fast (linear) fusion against the paper's Adam fusion on the tiny held-out clip's frames, from the
    same exact images: within 1 mm of each other, and no farther from the truth."""
    ds = tiny_dataset
    (cid,) = ds.clip_ids(split="test")
    clip = ds.load_clip(cid)
    tmpl = ds.template(clip.template)
    bo = ds.pose_body(clip)
    t = list(range(0, clip.num_frames, max(1, clip.num_frames // 6)))
    gt = to_body_frame(torch.from_numpy(clip.garment_vertices), bo.root_transform)[t]
    bv = to_body_frame(bo.vertices, bo.root_transform)[t]
    raster = rasterize_template(tmpl.vertices, tmpl.faces, front_back_cameras(tmpl.vertices, 256))
    res = {}
    for mode in ("paper", "fast"):
        fu = Fuser(tmpl.vertices, tmpl.faces, raster, tmpl.garment_type, FusionConfig.preset("full", mode=mode))
        pos, nrm = oracle_images(fu.renderer, gt, tmpl.faces)
        res[mode] = fu(pos, nrm, bv, body.faces).vertices
    between = rmse(res["fast"], res["paper"])
    e = {m: rmse(v, gt) for m, v in res.items()}
    print(f"paper {e['paper'].mean():.2f} mm, fast {e['fast'].mean():.2f} mm, between {between.mean():.2f} mm "
          f"(max {between.max():.2f}) over {len(t)} frames")
    assert (between <= 1.0).all(), between
    assert e["fast"].mean() <= e["paper"].mean() * 1.02
