import numpy as np
import pytest
import torch

from skinfree.errors import SkinfreeError
from skinfree.motion import MotionClip, generate_motion, motion_names, parse_motion_spec

# (vertices, faces) of each body the interface tests run on: anny, and SMPL through smplx on a synthetic
# model file of SMPL's structure (tests/smpl_testutil.py; the real files are licensed)
_SIZES = {"anny": (13718, 27420), "smpl": (450, 896)}


@pytest.fixture(scope="module", params=sorted(_SIZES))
def any_body(request, tmp_path_factory):
    if request.param == "anny":
        return request.getfixturevalue("body")
    from smpl_testutil import write_smpl_npz

    from skinfree.body import get_body

    return get_body(f"smpl:{write_smpl_npz(tmp_path_factory.mktemp('smpl'))}")


def _kind(body) -> str:
    return body.name.split(":")[0]


def _taller(body) -> np.ndarray:
    """A shape vector of a visibly taller body."""
    s = body.default_shape().copy()
    if _kind(body) == "anny":
        s[body.shape_names.index("height")] = 0.9
    else:
        s[0] = 2.0  # the synthetic SMPL model's beta0 adds 5 cm of height per unit
    return s


def test_body_interface(any_body):
    body = any_body
    nv, nf = _SIZES[_kind(body)]
    assert body.num_vertices == nv
    assert body.faces.shape == (nf, 3) and body.faces.dtype == torch.int64
    w = body.skinning_weights
    assert w.shape == (body.num_vertices, len(body.bone_names))
    assert torch.allclose(w.sum(1), torch.ones(body.num_vertices), atol=1e-5)
    out = body.forward(torch.zeros(3, len(body.bone_names), 3))
    assert out.vertices.shape == (3, body.num_vertices, 3) and out.vertices.dtype == torch.float32
    assert torch.allclose(out.vertices[0], body.rest_vertices(), atol=1e-5)
    assert out.bone_transforms.shape == (3, len(body.bone_names), 4, 4)


def test_body_root_transform_is_the_global_rigid_motion(any_body):
    body = any_body
    j = len(body.bone_names)
    poses = torch.zeros(1, j, 3)
    poses[0, 0] = torch.tensor([0.0, 0.0, 0.7])
    tr = torch.tensor([[0.1, -0.2, 0.05]])
    out = body.forward(poses, tr)
    rest = body.rest_vertices()
    m = out.root_transform[0]
    rigid = rest @ m[:3, :3].T + m[:3, 3]
    assert (rigid - out.vertices[0]).abs().max() < 1e-4


def test_body_shape_changes_the_body(any_body):
    body = any_body
    a, b = body.rest_vertices(), body.rest_vertices(_taller(body))
    assert (b[:, 2].max() - b[:, 2].min()) > (a[:, 2].max() - a[:, 2].min()) + 0.02
    with pytest.raises(SkinfreeError):
        body.rest_vertices(np.zeros(3))


@pytest.mark.parametrize("kind", motion_names())
def test_motions_start_at_rest_and_move(body, kind):
    m = generate_motion(kind, body.bone_names, num_frames=60, seed=3)
    assert m.poses.shape == (60, len(body.bone_names), 3)
    assert np.abs(m.poses[0]).max() == 0 and np.abs(m.root_translation[0]).max() == 0
    v = body.forward(torch.from_numpy(m.poses), torch.from_numpy(m.root_translation)).vertices
    assert (v - v[:1]).norm(dim=-1).max() > 0.1  # a real motion, not a frozen body
    # no vertex moves faster than 6 m/s (20 cm per frame at 30 fps): nothing teleports
    assert (v[1:] - v[:-1]).norm(dim=-1).max() < 0.2


def test_travel_moves_and_tilts_the_root(body):
    """The one kind whose root moves and tilts (the others keep it upright and nearly still)."""
    out = {}
    for kind in ("travel", "walk"):
        m = generate_motion(kind, body.bone_names, num_frames=75, seed=0)
        out[kind] = body.forward(torch.from_numpy(m.poses), torch.from_numpy(m.root_translation)).root_transform
    r, p = out["travel"][:, :3, :3], out["travel"][:, :3, 3]
    tilt = torch.rad2deg(torch.arccos(r[:, 2, 2].clamp(-1, 1)))  # angle of the body's up axis from world up
    speed = (p[1:] - p[:-1]).norm(dim=1) * 30
    assert float(tilt[0]) < 1e-3 and 10 < float(tilt.max()) < 30
    assert 0.5 < float(speed.max()) < 1.2
    assert float(torch.rad2deg(torch.arccos(out["walk"][:, 2, 2].clamp(-1, 1))).max()) < 1e-3


def test_gait_spreads_and_turns_the_legs(body):
    """The one kind that moves the hips out of the walking plane: the knees part beyond their rest gap and the
    thighs turn, where walk only swings them forward and back."""
    gap, turn = {}, {}
    for kind in ("gait", "walk"):
        m = generate_motion(kind, body.bone_names, num_frames=75, seed=0)
        bt = body.forward(torch.from_numpy(m.poses)).bone_transforms
        kl, kr = (bt[:, body.bone_names.index(f"lowerleg01.{s}"), 0, 3] for s in "LR")
        gap[kind] = (kl - kr) - (kl - kr)[0]
        turn[kind] = np.abs(m.poses[:, body.bone_names.index("upperleg01.L"), 2]).max()
    assert float(gap["walk"].abs().max()) < 0.01
    assert 0.08 < float(gap["gait"].max()) < 0.25  # metres wider than at rest: the legs spread
    assert float(gap["gait"].min()) < 0  # and cross inwards
    assert turn["walk"] == 0 and np.degrees(turn["gait"]) > 5


def test_no_motion_falls_faster_than_gravity(body):
    """A body can only push on the floor, so its root never accelerates downward faster than g; the jump once
    snapped from landing into the next crouch at 4 g, and the cloth, which falls at g, flew off it."""
    from skinfree.motion.generators import GRAVITY

    for kind in motion_names():
        for seed in range(12):
            for amplitude in (1.0, 1.35):
                m = generate_motion(kind, body.bone_names, num_frames=90, seed=seed, amplitude=amplitude)
                down = np.diff(m.root_translation[:, 2], 2).min() * m.fps**2
                assert down >= -GRAVITY * 1.001, (kind, seed, amplitude, down)
    jump = generate_motion("jump", body.bone_names, num_frames=90, seed=7)
    z = jump.root_translation[:, 2]
    acc = np.diff(z, 2) * jump.fps**2
    assert z.max() > 0.05 and z.min() < -0.15  # it still leaves the ground and crouches
    assert np.isclose(acc.min(), -GRAVITY, atol=1e-6)  # and its flight is ballistic


def test_motion_seeds(body):
    a = generate_motion("walk", body.bone_names, num_frames=40, seed=1)
    b = generate_motion("walk", body.bone_names, num_frames=40, seed=1)
    c = generate_motion("walk", body.bone_names, num_frames=40, seed=2)
    assert np.array_equal(a.poses, b.poses)
    assert np.abs(a.poses - c.poses).max() > 1e-3
    assert a.name == "walk_01" and parse_motion_spec(a.name) == ("walk", 1)
    with pytest.raises(SkinfreeError):
        parse_motion_spec("moonwalk_01")
    with pytest.raises(SkinfreeError):
        generate_motion("moonwalk", body.bone_names, num_frames=4)


def test_motion_save_load(tmp_path, body):
    m = generate_motion("dance", body.bone_names, num_frames=12, seed=0)
    m.save(tmp_path / "d.npz")
    r = MotionClip.load(tmp_path / "d.npz")
    assert r.name == m.name and r.fps == m.fps and r.bone_names == m.bone_names
    assert np.array_equal(r.poses, m.poses) and np.array_equal(r.root_translation, m.root_translation)
    r.check_bones(body.bone_names)
    with pytest.raises(SkinfreeError, match="bones"):
        MotionClip("x", m.poses[:, :10], m.root_translation, 30, m.bone_names[:10]).check_bones(body.bone_names)
    (tmp_path / "bad.npz").write_bytes(b"not a zip")
    with pytest.raises(SkinfreeError, match="corrupt"):
        MotionClip.load(tmp_path / "bad.npz")
