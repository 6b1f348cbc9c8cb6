import numpy as np
import pytest
import torch
import trimesh

from skinfree.errors import SkinfreeError
from skinfree.geometry.sdf import BodySDF

R = 0.5


@pytest.fixture(scope="module")
def sphere():
    m = trimesh.creation.icosphere(subdivisions=4, radius=R)
    return np.asarray(m.vertices, np.float32), np.asarray(m.faces)


def _overlapping_spheres():
    """Two unit-ish spheres that intersect, as one self-intersecting mesh (like an arm cutting a torso)."""
    a = trimesh.creation.icosphere(subdivisions=4, radius=R)
    b = trimesh.creation.icosphere(subdivisions=4, radius=R)
    b.apply_translation([0.6, 0, 0])
    v = np.concatenate([a.vertices, b.vertices]).astype(np.float32)
    f = np.concatenate([a.faces, b.faces + len(a.vertices)])
    return v, f


def test_sphere_distance_sign_and_gradient(sphere):
    v, f = sphere
    rng = np.random.default_rng(0)
    d = rng.normal(size=(1, 300, 3))
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    r = rng.uniform(0.1, 0.9, size=(1, 300, 1))
    p = torch.tensor(d * r, dtype=torch.float32, requires_grad=True)
    sdf = BodySDF(v[None], f)
    s = sdf(p)
    # the icosphere's flat faces sit slightly inside the true sphere: within 3 mm here
    np.testing.assert_allclose(s.detach().numpy(), (r[..., 0] - R), atol=3e-3)
    s.sum().backward()
    # gradient of the distance points radially outward, inside and outside alike
    cos = (p.grad * torch.tensor(d, dtype=torch.float32)).sum(-1)
    assert float(cos.min()) > 0.97


def test_gradient_matches_finite_differences(sphere):
    v, f = sphere
    sdf = BodySDF(v[None], f, sign_mode="winding")
    p = torch.tensor([[[0.2, 0.1, -0.05], [0.3, 0.5, 0.4], [-0.1, 0.0, 0.45]]], dtype=torch.float32, requires_grad=True)
    sdf(p).sum().backward()
    h = 1e-4
    for i in range(3):
        for k in range(3):
            dp = torch.zeros_like(p)
            dp[0, i, k] = h
            fd = (sdf.query(p.detach() + dp)[0] - sdf.query(p.detach() - dp)[0])[0, i] / (2 * h)
            assert float(fd) == pytest.approx(float(p.grad[0, i, k]), abs=2e-2)


def test_winding_sign_is_right_where_pseudo_normals_fail():
    v, f = _overlapping_spheres()
    # inside sphere A, outside sphere B, but closest to B's surface (which lies inside A)
    p = np.array([[[0.08, 0.0, 0.0], [0.07, 0.05, 0.0], [0.085, -0.04, 0.03]]], np.float32)
    w = BodySDF(v[None], f, sign_mode="winding").query(p)[0]
    n = BodySDF(v[None], f, sign_mode="normal").query(p)[0]
    c = BodySDF(v[None], f, sign_mode="cached").query(p)[0]
    assert (w < 0).all() and (c < 0).all()
    assert (n > 0).all()  # the pseudo-normal sign says "outside": wrong


def test_cached_sign_equals_winding_along_a_random_walk():
    v, f = _overlapping_spheres()
    rng = np.random.default_rng(1)
    p = rng.uniform(-0.7, 1.3, size=(1, 400, 3)).astype(np.float32) * [1, 0.8, 0.8]
    p = p.astype(np.float32)
    cached = BodySDF(v[None], f, sign_mode="cached")
    exact = BodySDF(v[None], f, sign_mode="winding")
    for _ in range(12):
        np.testing.assert_array_equal(np.sign(cached.query(p)[0].numpy()), np.sign(exact.query(p)[0].numpy()))
        p = (p + rng.normal(scale=0.01, size=p.shape)).astype(np.float32)
    # most queries reused cached signs
    assert cached.stats["winding_points"] < 0.5 * cached.stats["points"]


def test_batched_frames_and_refit(sphere):
    v, f = sphere
    bodies = np.stack([v, v + [1.2, 0, 0]]).astype(np.float32)
    sdf = BodySDF(bodies, f)
    p = np.zeros((2, 1, 3), np.float32)
    d = sdf.query(p)[0].numpy()
    assert d[0, 0] == pytest.approx(-R, abs=3e-3)
    assert d[1, 0] == pytest.approx(1.2 - R, abs=3e-3)
    sdf.update(np.stack([v + [1.2, 0, 0], v]))
    d = sdf.query(p)[0].numpy()
    assert d[0, 0] == pytest.approx(1.2 - R, abs=3e-3)
    assert d[1, 0] == pytest.approx(-R, abs=3e-3)
    assert sdf.inside(p).tolist() == [[False], [True]]


def test_bad_input(sphere):
    v, f = sphere
    with pytest.raises(SkinfreeError, match="sign mode"):
        BodySDF(v[None], f, sign_mode="magic")
    with pytest.raises(SkinfreeError, match="out of range"):
        BodySDF(v[None], f + len(v))
    bad = v.copy()[None]
    bad[0, 3, 1] = np.nan
    with pytest.raises(SkinfreeError, match="non-finite"):
        BodySDF(bad, f)
    sdf = BodySDF(v[None], f)
    with pytest.raises(SkinfreeError, match="not finite"):
        sdf.query(np.full((1, 2, 3), np.nan, np.float32))
    with pytest.raises(SkinfreeError, match=r"\(1, N, 3\)"):
        sdf.query(np.zeros((2, 2, 3), np.float32))


def test_outside_bound_gives_the_exact_collision_loss_and_gradient():
    v, f = _overlapping_spheres()
    rng = np.random.default_rng(2)
    p = (rng.uniform(-0.7, 1.3, size=(1, 400, 3)) * [1, 0.8, 0.8]).astype(np.float32)
    fast = BodySDF(v[None], f, sign_mode="cached")
    exact = BodySDF(v[None], f, sign_mode="winding")
    for _ in range(10):
        a = torch.tensor(p, requires_grad=True)
        b = torch.tensor(p, requires_grad=True)
        la = torch.relu(-fast(a, outside_bound_ok=True)).sum()
        lb = torch.relu(-exact(b)).sum()
        la.backward()
        lb.backward()
        assert la.item() == pytest.approx(lb.item(), rel=1e-5, abs=1e-7)
        torch.testing.assert_close(a.grad, b.grad, atol=1e-5, rtol=0)
        p = (p + rng.normal(scale=0.01, size=p.shape)).astype(np.float32)
    assert fast.stats["skipped_points"] > 0.3 * fast.stats["points"]
