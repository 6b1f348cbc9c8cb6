"""Attribute renderer (linear, differentiable), vertex normals, RGB encodings and body-frame normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from render_testutil import body_garment
from skinfree.errors import SkinfreeError
from skinfree.geometry import (
    directions_from_body_frame,
    directions_to_body_frame,
    from_body_frame,
    to_body_frame,
    vertex_normals,
)
from skinfree.render import (
    AttributeRenderer,
    PositionEncoding,
    decode_normals,
    encode_normals,
    front_back_cameras,
    rasterize_template,
)


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=1, radius=0.3)
    v, f = m.vertices.astype(np.float32), m.faces.astype(np.int64)
    r = rasterize_template(v, f, front_back_cameras(v, 12))
    return v, f, AttributeRenderer(r)


@pytest.fixture(scope="module")
def garment():
    g = body_garment()
    r = rasterize_template(g.vertices, g.faces, front_back_cameras(g.vertices, 96))
    return g, AttributeRenderer(r)


def test_render_is_linear_and_zero_outside_mask(garment):
    g, rend = garment
    gen = torch.Generator().manual_seed(0)
    x = torch.randn(2, g.num_vertices, 4, generator=gen)
    y = torch.randn(2, g.num_vertices, 4, generator=gen)
    a, b = 0.7, -2.3
    lhs = rend(a * x + b * y)
    rhs = a * rend(x) + b * rend(y)
    assert lhs.shape == (2, 2, 4, 96, 96)
    assert torch.allclose(lhs, rhs, atol=1e-5)
    outside = rend.mask.expand_as(lhs[0]) == 0
    assert (lhs[:, outside] == 0).all()
    # barycentrics sum to one: a constant attribute renders as that constant on the silhouette
    const = rend(torch.full((1, g.num_vertices, 1), 0.25))[0]
    assert torch.allclose(const[rend.mask > 0], torch.tensor(0.25))
    assert rend.mask.sum() > 1000
    # the covered-pixel path agrees with the image path
    px = rend.render_pixels(x)
    assert px.shape == (2, int(rend.mask.sum()), 4) and torch.equal(px, rend.pixels(rend(x)))


def test_gradient_matches_finite_differences(sphere):
    v, f, rend = sphere
    attr = torch.randn(1, len(v), 2, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(rend, (attr,), eps=1e-6, atol=1e-7)
    assert torch.autograd.gradcheck(rend.render_pixels, (attr,), eps=1e-6, atol=1e-7)
    img = torch.randn(1, 2, 2, 12, 12, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda i: rend.sample(i).values, (img,), eps=1e-6, atol=1e-7, fast_mode=True)


def test_fusion_style_optimisation_reaches_target(garment):
    """The renderer is what fusion optimises through: fitting vertices to images recovers visible vertices."""
    g, rend = garment
    target_v = torch.from_numpy(g.vertices) + 0.01
    target = rend(target_v[None])
    x = torch.from_numpy(g.vertices).clone().requires_grad_(True)
    opt = torch.optim.Adam([x], lr=2e-3)
    for _ in range(100):
        opt.zero_grad()
        loss = (rend(x[None]) - target).abs().sum()
        loss.backward()
        opt.step()
    touched = (rend.raster.vertex_pixel_lookup()[1] > 0).any(0)
    err = (x.detach() - target_v).norm(dim=1)
    assert err[touched].median() < 2e-3
    # a vertex that weighs on no pixel gets no gradient: the image loss alone cannot move it
    assert torch.allclose(err[~touched], torch.tensor(0.01 * 3**0.5)) and (~touched).sum() > 0


def test_sample_reads_vertex_values_back(garment):
    g, rend = garment
    x = torch.from_numpy(g.vertices)
    attr = torch.stack([x, 2 * x])
    imgs = rend(attr).requires_grad_(True)
    s = rend.sample(imgs)
    assert s.values.shape == (2, g.num_vertices, 3) and s.weight.shape == (g.num_vertices,)
    vis = s.weight > 0
    assert torch.equal(vis, rend.raster.visibility.any(0))
    assert (s.view[vis] >= 0).all() and (s.view[~vis] == -1).all() and (s.values[:, ~vis] == 0).all()
    assert vis.float().mean() > 0.85  # front and back see most of a torso garment
    assert torch.allclose(s.values[1], 2 * s.values[0], atol=1e-5)  # linear in the images
    # reading template positions back lands near each vertex: the taps show points within two pixel
    # footprints of it (a hard bound), and typically much closer
    cam = rend.raster.cameras
    foot = torch.stack([torch.from_numpy(c.project(g.vertices)[1] / c.K[0, 0]) for c in cam]).float()  # (V, N)
    d = (s.values[0] - x).norm(dim=1)
    bound = foot.gather(0, s.view.clamp_min(0)[None]).squeeze(0) * 2.0
    assert (d[vis] <= bound[vis] + 1e-6).all()
    assert d[vis].median() < 0.1 * foot.mean()
    s.values.sum().backward()
    assert imgs.grad.abs().sum() > 0


def test_renderer_rejects_bad_attributes(garment):
    g, rend = garment
    with pytest.raises(SkinfreeError, match=f"\\(B, {g.num_vertices}, C\\)"):
        rend(torch.zeros(1, g.num_vertices - 1, 3))
    x = torch.zeros(1, g.num_vertices, 3)
    x[0, 4, 1] = float("nan")
    with pytest.raises(SkinfreeError, match="non-finite"):
        rend(x)
    with pytest.raises(SkinfreeError, match="images must be"):
        rend.sample(torch.zeros(1, 2, 3, 8, 8))


def test_vertex_normals_area_weighted_unit_and_differentiable():
    m = trimesh.creation.icosphere(subdivisions=3, radius=0.5)
    v = torch.from_numpy(m.vertices)
    n = vertex_normals(v, m.faces)
    assert torch.allclose(n.norm(dim=1), torch.ones(len(v), dtype=n.dtype))
    assert (n * v / v.norm(dim=1, keepdim=True)).sum(1).min() > 0.999  # outward and radial
    # area weighting: a vertex shared by a big and a tiny triangle follows the big one
    vv = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 0.01], [0.01, 0, 0]])
    ff = np.array([[0, 1, 2], [0, 4, 3]])
    nn = vertex_normals(vv, ff)
    assert nn[0, 2] > 0.99
    batched = vertex_normals(v[None].repeat(2, 1, 1), m.faces)
    assert torch.allclose(batched[1], n)
    assert np.allclose(vertex_normals(m.vertices, m.faces), n.numpy())
    small = trimesh.creation.icosphere(subdivisions=0)
    x = torch.from_numpy(small.vertices).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: vertex_normals(p, small.faces), (x,), eps=1e-6, atol=1e-6)


def test_encodings_roundtrip():
    rng = np.random.default_rng(1)
    p = rng.normal(0, 0.4, (500, 3)) * [1, 0.3, 2]
    enc = PositionEncoding.from_vertices([p[:200], torch.from_numpy(p[200:])], margin=0.05)
    e = enc.encode(p)
    assert e.min() > 0 and e.max() < 1 and np.allclose(enc.decode(e), p)
    assert np.allclose(enc.scale, enc.scale[0])  # isotropic: one metre is one RGB distance on every axis
    aniso = PositionEncoding.from_vertices(p, margin=0.0, isotropic=False)
    ea = aniso.encode(p)
    assert np.allclose(ea.min(0), 0) and np.allclose(ea.max(0), 1)
    again = PositionEncoding.from_dict(enc.to_dict())
    assert np.array_equal(again.lo, enc.lo) and np.array_equal(again.hi, enc.hi)
    img = torch.from_numpy(p[:64].T.reshape(1, 1, 3, 8, 8)).float()
    assert torch.allclose(enc.decode(enc.encode(img, dim=2), dim=-3), img, atol=1e-6)
    n = vertex_normals(trimesh.creation.icosphere().vertices, trimesh.creation.icosphere().faces)
    rgb = encode_normals(n)
    assert rgb.min() >= 0 and rgb.max() <= 1 and np.allclose(decode_normals(rgb), n)
    assert np.allclose(np.linalg.norm(decode_normals(rgb * 0.9 + 0.05, normalize=True), axis=1), 1)
    with pytest.raises(SkinfreeError):
        PositionEncoding.from_vertices(np.ones((4, 3)))
    with pytest.raises(SkinfreeError):
        PositionEncoding.from_dict({"lo": [0, 0, 0]})
    with pytest.raises(SkinfreeError, match="3 channels"):
        enc.encode(np.zeros((4, 2)))


def _random_rigid(t: int, seed: int = 0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    m = np.tile(np.eye(4), (t, 1, 1))
    m[:, :3, :3] = Rotation.random(t, random_state=seed).as_matrix()
    m[:, :3, 3] = np.random.default_rng(seed).normal(0, 2, (t, 3))
    return m


def test_body_frame_roundtrip_numpy_and_torch():
    root = _random_rigid(3)
    v = np.random.default_rng(2).normal(size=(3, 50, 3))
    q = to_body_frame(v, root)
    assert np.allclose(from_body_frame(q, root), v)
    # the root transform maps body-frame points to the world: R q + t
    assert np.allclose(np.einsum("tij,tnj->tni", root[:, :3, :3], q) + root[:, None, :3, 3], v)
    qt = to_body_frame(torch.from_numpy(v), torch.from_numpy(root))
    assert torch.is_tensor(qt) and np.allclose(qt.numpy(), q)
    assert np.allclose(to_body_frame(v[0], root[0]), q[0])
    d = directions_to_body_frame(v, root)
    assert np.allclose(np.linalg.norm(d, axis=-1), np.linalg.norm(v, axis=-1))
    assert np.allclose(directions_from_body_frame(d, root), v)
    with pytest.raises(SkinfreeError, match="rigid"):
        to_body_frame(v, root * 2)
    with pytest.raises(SkinfreeError, match=r"\(T, 4, 4\)"):
        to_body_frame(v, root[0])
    bad = v.copy()
    bad[0, 0, 0] = np.inf
    with pytest.raises(SkinfreeError, match="non-finite"):
        to_body_frame(bad, root)
