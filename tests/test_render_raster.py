"""The template rasterizer against an independent ray caster (embree via trimesh), on real meshes."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from render_testutil import body_garment, embree_first_hit, moller_trumbore
from skinfree.body import get_body
from skinfree.errors import SkinfreeError
from skinfree.render import (
    Camera,
    DegenerateTriangleWarning,
    PositionEncoding,
    AttributeRenderer,
    TemplateRaster,
    front_back_cameras,
    rasterize_template,
)


def _real_meshes():
    body = get_body()
    meshes = {"anny_rest": (body.rest_vertices().numpy(), body.faces.numpy())}
    g = body_garment()
    meshes["body_cut_shirt"] = (g.vertices, g.faces)
    return meshes


MESHES = _real_meshes()


@pytest.fixture(scope="module", params=sorted(MESHES) + ["tiny_tshirt"])
def rastered(request):
    if request.param == "tiny_tshirt":  # the generator's real t-shirt template (simulated tiny dataset)
        t = request.getfixturevalue("tiny_dataset").template("tshirt")
        v, f = t.vertices, t.faces
    else:
        v, f = MESHES[request.param]
    cams = front_back_cameras(v, 256)
    return v, f, cams, rasterize_template(v, f, cams)


def test_triangle_ids_and_barycentrics_match_ray_caster(rastered):
    v, f, cams, r = rastered
    v64 = np.asarray(v, np.float64)
    for s, cam in enumerate(cams):
        ours = r.pix_to_face[s].reshape(-1).numpy()
        ref = embree_first_hit(v64, f, cam)
        fg = (ours >= 0) | (ref >= 0)
        assert fg.sum() > 1000
        agree = (ours[fg] == ref[fg]).mean()
        assert agree >= 0.999, f"{cam.name}: triangle ids agree on {agree:.5f} of foreground pixels"
        same = np.nonzero((ours == ref) & (ours >= 0))[0]
        dirs = cam.ray_directions().reshape(-1, 3)[same]
        t, bary = moller_trumbore(cam.center, dirs, v64[f[ours[same]]])
        assert (t > 0).all()
        ours_b = r.bary[s].reshape(-1, 3)[same].numpy().astype(np.float64)
        err = np.abs(ours_b - bary).max()
        assert err < 1e-5, f"{cam.name}: barycentric error {err:.3g}"


def test_position_image_decodes_to_template_surface(rastered):
    v, f, cams, r = rastered
    v64 = np.asarray(v, np.float64)
    enc = PositionEncoding.from_vertices(v)
    img = AttributeRenderer(r)(enc.encode(torch.from_numpy(np.asarray(v, np.float32)))[None])[0]  # (V,3,H,W)
    pos = enc.decode(img, dim=1).permute(0, 2, 3, 1).numpy()  # (V,H,W,3)
    for s, cam in enumerate(cams):
        p2f = r.pix_to_face[s].reshape(-1).numpy()
        cov = np.nonzero(p2f >= 0)[0]
        dirs = cam.ray_directions().reshape(-1, 3)[cov]
        # The surface point seen through each pixel centre: the pixel's ray meets its triangle (float64).
        t, bary = moller_trumbore(cam.center, dirs, v64[f[p2f[cov]]])
        assert (bary > -1e-9).all()
        surf = cam.center + t[:, None] * dirs
        err = np.linalg.norm(pos[s].reshape(-1, 3)[cov] - surf, axis=1).max()
        assert err < 1e-5, f"{cam.name}: decoded position off the surface by {err:.3g} m"
        assert (img[s].reshape(3, -1)[:, p2f < 0] == 0).all()


def test_vertex_pixel_lookup_is_the_max_weight_pixel(rastered):
    v, f, cams, r = rastered
    pix, w = r.vertex_pixel_lookup()
    assert pix.shape == (2, len(v)) and ((pix >= 0) == (w > 0)).all()
    assert 0.2 < (w > 0).float().mean() < 1.0
    ff = torch.as_tensor(np.asarray(f))
    for s in range(2):
        p2f = r.pix_to_face[s].reshape(-1)
        bary = r.bary[s].reshape(-1, 3)
        ids = torch.nonzero(w[s] > 0).squeeze(1)
        corners = ff[p2f[pix[s, ids]]]  # every chosen pixel's triangle has the vertex as a corner
        hit = corners == ids[:, None]
        assert hit.any(1).all()
        assert torch.allclose((bary[pix[s, ids]] * hit).sum(1), w[s, ids])
        # brute force: no covered pixel gives a vertex a larger weight than the chosen one
        cov = torch.nonzero(p2f >= 0).squeeze(1)
        best = torch.zeros(len(v)).scatter_reduce(0, ff[p2f[cov]].reshape(-1), bary[cov].reshape(-1), "amax")
        assert torch.allclose(best, w[s])


def _grid(n: int, size: float, y: float):
    xs = np.linspace(-size / 2, size / 2, n)
    gx, gz = np.meshgrid(xs, xs)
    v = np.stack([gx.ravel(), np.full(n * n, y), gz.ravel()], 1)
    k = np.arange(n * n).reshape(n, n)
    a, b, c, d = k[:-1, :-1].ravel(), k[:-1, 1:].ravel(), k[1:, :-1].ravel(), k[1:, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)])


def test_visibility_respects_occlusion_and_silhouette():
    # a small sheet in front (y = -0.1) of a big one (y = +0.1): the front camera sees the big sheet's
    # centre vertices only through... nothing: they are hidden; the back camera sees them.
    vf, ff = _grid(11, 0.4, -0.1)
    vb, fb = _grid(21, 1.0, 0.1)
    v = np.concatenate([vf, vb])
    f = np.concatenate([ff, fb + len(vf)])
    r = rasterize_template(v, f, front_back_cameras(v, 128))
    vis = r.visibility
    small, big = slice(0, len(vf)), slice(len(vf), len(v))
    hidden = (np.abs(vb[:, 0]) < 0.18) & (np.abs(vb[:, 2]) < 0.18)
    exposed = ~((np.abs(vb[:, 0]) < 0.22) & (np.abs(vb[:, 2]) < 0.22))
    assert vis[0, small].all()  # the small sheet is fully visible from the front
    assert not vis[0, big][hidden].any() and vis[0, big][exposed].all()
    assert vis[1, big].all() and not vis[1, small].any()  # from the back the big sheet hides the small one
    taps, tw, q = r.vertex_samples()
    assert torch.allclose(tw[vis].sum(-1), torch.ones(int(vis.sum())))
    assert (q[~vis] == 0).all() and (q[vis] > 0).all() and (q <= 1 + 1e-6).all()


def test_silhouette_inside_frame_and_cameras():
    v, f = MESHES["body_cut_shirt"]
    cams = front_back_cameras(v, 128, fov_deg=30, margin=0.1)
    front, back = cams
    assert front.center[1] < v[:, 1].min() and back.center[1] > v[:, 1].max()
    for cam in cams:
        uv, z = cam.project(v)
        assert (z > 0).all()
        # margin 0.1 of the half-size kept free on the tightest side, none crossed
        assert uv.min() >= 0.1 * 64 - 1e-6 and uv.max() <= 128 - 0.1 * 64 + 1e-6
        assert min(uv.min(), 128 - uv.max()) < 0.1 * 64 + 1.0
        centre = (v.min(0) + v.max(0)) / 2
        c_uv, _ = cam.project(centre)
        assert np.allclose(c_uv, 64.0)
        again = Camera.from_dict(cam.to_dict())
        assert np.allclose(again.project(v)[0], uv)
        half = cam.with_image_size(64)
        assert np.allclose(half.project(v)[0], uv / 2)
    # the body faces -y: the front camera sees the chest (+x of the body appears on the image right)
    assert front.project(np.array([0.1, 0, 0]))[0][0] > 64 > back.project(np.array([0.1, 0, 0]))[0][0]
    # torch and numpy projection agree
    pt, zt = front.project(torch.from_numpy(v))
    assert np.allclose(pt.numpy(), front.project(v)[0])


def test_degenerate_triangles_are_dropped_with_count():
    v, f = MESHES["body_cut_shirt"]
    v = np.concatenate([v, [[0.0, 0.0, 0.1], [0.0, 0.0, 0.1], [0.01, 0.0, 0.2]]]).astype(np.float32)
    n = len(v)
    f = np.concatenate([f, [[n - 3, n - 2, n - 1], [n - 1, n - 1, 0]]])
    cams = front_back_cameras(v, 64)
    with pytest.warns(DegenerateTriangleWarning, match="dropped 2 degenerate triangles"):
        r = rasterize_template(v, f, cams)
    assert not np.isin(r.pix_to_face.numpy(), [len(f) - 2, len(f) - 1]).any()
    assert r.meta["degenerate_dropped"] == 2


def test_bad_inputs_raise_one_line_errors():
    v, f = MESHES["body_cut_shirt"]
    cams = front_back_cameras(v, 32)
    bad = v.copy()
    bad[3, 1] = np.nan
    with pytest.raises(SkinfreeError, match="non-finite"):
        rasterize_template(bad, f, cams)
    with pytest.raises(SkinfreeError, match="non-finite"):
        front_back_cameras(bad)
    with pytest.raises(SkinfreeError, match="face indices"):
        rasterize_template(v, np.concatenate([f, [[0, 1, len(v)]]]), cams)
    away = Camera(cams[0].K, np.diag([1.0, 1.0, -1.0, 1.0]) @ cams[0].world_to_cam, 32, 32, "away")
    with pytest.raises(SkinfreeError, match="camera 'away' sees no pixel"):
        rasterize_template(v, f, [away])
    with pytest.raises(SkinfreeError, match="degenerate"):
        rasterize_template(np.zeros((3, 3)), np.array([[0, 1, 2]]), cams)


def test_save_load_roundtrip(tmp_path, rastered):
    _, _, _, r = rastered
    p = tmp_path / "r.npz"
    r.save(p)
    r2 = TemplateRaster.load(p)
    assert torch.equal(r2.pix_to_face, r.pix_to_face) and torch.equal(r2.bary, r.bary)
    assert torch.equal(r2.faces, r.faces) and r2.num_vertices == r.num_vertices
    assert [c.to_dict() for c in r2.cameras] == [c.to_dict() for c in r.cameras]
    assert r2.fingerprint() == r.fingerprint() != ""
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(SkinfreeError, match="corrupt"):
        TemplateRaster.load(tmp_path / "junk.npz")
