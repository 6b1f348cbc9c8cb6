"""Pinned garment vertices and the collision body of the cloth simulator."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from skinfree.sim.cloth import _PinRig


def _patch(n=400, seed=0):
    rng = np.random.default_rng(seed)
    body = rng.normal(size=(n, 3)) * np.array([0.15, 0.1, 0.3])
    return body


def test_pins_follow_a_rigid_body_motion_exactly():
    body = _patch()
    pins = body[:30] + 0.012  # waistband 12 mm off the skin
    rig = _PinRig(body, np.arange(30), pins)
    np.testing.assert_allclose(rig.targets(body), pins, atol=1e-6)
    r = Rotation.from_rotvec([0.2, -0.4, 0.7]).as_matrix()
    t = np.array([0.3, -1.1, 0.05])
    np.testing.assert_allclose(rig.targets(body @ r.T + t), pins @ r.T + t, atol=1e-5)


def test_neighbouring_pins_keep_their_spacing_when_the_skin_slides():
    """Skin sliding under the band (a shear of the patch, each vertex jittered by 5 mm) keeps the band's
    edges near their length; a pin tied to one body vertex takes the full jitter."""
    rng = np.random.default_rng(1)
    t = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    ring = np.stack([0.15 * np.cos(t), 0.1 * np.sin(t), np.zeros_like(t)], 1)
    skin = np.concatenate([ring * s + [0, 0, z] for s in (0.9, 1.0) for z in np.linspace(-0.05, 0.05, 9)])
    band = ring * 1.1
    nearest = np.argmin(np.linalg.norm(skin[None] - band[:, None], axis=2), axis=1)
    rig = _PinRig(skin, nearest, band)
    moved = skin + rng.normal(scale=0.005, size=skin.shape)
    moved[:, 0] += 0.2 * skin[:, 2]  # shear
    edge = lambda p: np.linalg.norm(np.roll(p, -1, 0) - p, axis=1)  # noqa: E731
    rest = edge(band)
    rig_stretch = np.abs(edge(rig.targets(moved)) / rest - 1).max()
    vertex_stretch = np.abs(edge(moved[nearest] + (band - skin[nearest])) / rest - 1).max()
    assert rig_stretch < 0.1 and rig_stretch < 0.5 * vertex_stretch, (rig_stretch, vertex_stretch)


def test_hand_faces_are_the_hands_only(body):
    hand = body.hand_faces()
    faces = body.faces.numpy()
    assert hand.dtype == bool and hand.shape == (len(faces),)
    assert 0.05 < hand.mean() < 0.4
    rest = body.rest_vertices().numpy()
    c = rest[faces[hand]].mean(1)
    # anny's A-pose: hands hang beside and below the hips, far out to the sides
    assert np.abs(c[:, 0]).min() > 0.3
