"""SMPL / SMPL-X bodies through smplx, on synthetic model files of the real structure (the real ones are licensed)."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
import torch
from smpl_testutil import make_model_arrays, write_smpl_chumpy_pkl, write_smpl_npz

from skinfree.body import SmplBody, get_body
from skinfree.body.skinning import lbs, skinning_transforms
from skinfree.body.smpl_body import MODEL_TO_WORLD
from skinfree.errors import SkinfreeError

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp("models")
    write_smpl_npz(root)
    write_smpl_chumpy_pkl(root / "pkl" / "SMPL_FEMALE.pkl")
    write_smpl_npz(root / "smplx", "SMPLX_NEUTRAL.npz", num_joints=55)
    write_smpl_npz(root / "smplh", "SMPLH_MALE.npz", num_joints=52)
    return root


@pytest.fixture(scope="module")
def smpl(models) -> SmplBody:
    return get_body(f"smpl:{models}")


def test_loads_npz_and_original_pkl_alike(models, smpl):
    assert smpl.name == f"smpl:{(models / 'SMPL_NEUTRAL.npz').resolve()}" and smpl.gender == "neutral"
    assert get_body(smpl.name) is smpl  # the stored name gets the same body back
    # chumpy arrays + a sparse J_regressor, as in SMPL's own .pkl files, read without chumpy installed
    old = get_body(f"smpl:{models / 'pkl'}")
    assert old.gender == "female" and len(old.bone_names) == 24
    assert torch.equal(old.rest_vertices(), smpl.rest_vertices())
    assert smpl.bone_names[:3] == ["pelvis", "left_hip", "right_hip"] and smpl.bone_names[-1] == "right_hand"
    assert smpl.bone_parents[:4] == [-1, 0, 0, 0]
    assert smpl.shape_names == [f"beta{i}" for i in range(10)]


def test_world_frame_is_smpl_rotated_to_z_up(smpl):
    """Outputs are SMPL's y-up model frame turned z-up (x kept, y -> z, z -> -y), metres."""
    raw = make_model_arrays()["v_template"]
    rest = smpl.rest_vertices().numpy()
    assert np.abs(rest - raw @ MODEL_TO_WORLD.T).max() < 1e-5
    assert rest[:, 2].min() == pytest.approx(-1.15, abs=1e-4)  # the feet are the lowest, along z
    # the root translation is in the world frame
    out = smpl.forward(torch.zeros(1, 24, 3), torch.tensor([[0.0, 0.0, 0.5]]))
    assert torch.allclose(out.vertices[0], torch.from_numpy(rest) + torch.tensor([0.0, 0.0, 0.5]), atol=1e-5)


def test_bone_transforms_skin_like_smpl(smpl):
    """W(t) W(0)^-1 of the bone transforms is SMPL's skinning: LBS of the rest body rebuilds the posed body
    up to the pose blend shapes."""
    g = torch.Generator().manual_seed(0)
    poses = 0.4 * torch.randn(3, 24, 3, generator=g)
    tr = 0.2 * torch.randn(3, 3, generator=g)
    rest = smpl.forward(torch.zeros(1, 24, 3))
    assert torch.allclose(rest.bone_transforms[0, :, :3, :3], torch.eye(3).expand(24, 3, 3), atol=1e-6)
    out = smpl.forward(poses, tr)
    v = lbs(rest.vertices[0], smpl.skinning_weights, skinning_transforms(out.bone_transforms, rest.bone_transforms[0]))
    assert (v - out.vertices).norm(dim=-1).max() < 5e-3  # pose blend shapes of the synthetic model: ~1 mm
    assert (v - out.vertices).norm(dim=-1).max() > 0  # ... which are applied


def test_from_model_frame_handles_y_up_and_z_up_data(smpl):
    """Data posed in SMPL's frame (y-up) or already z-up (their global orientation stands the body along z)
    come out as the same world bodies as their own vertices rotated by data_to_world."""
    import roma

    g = torch.Generator().manual_seed(1)
    poses = (0.3 * torch.randn(2, 24, 3, generator=g)).numpy()
    transl = np.array([[0.1, 0.9, -0.2], [0.2, 0.95, -0.1]], np.float32)
    shape = np.zeros(10, np.float32)
    shape[0] = 1.0
    verts_model = smpl.model_frame(torch.from_numpy(poses), shape)[0].numpy()
    assert smpl.detect_up_axis(poses, shape) == "y"
    p, root = smpl.from_model_frame(poses, transl, shape, "y")
    got = smpl.forward(torch.from_numpy(p), torch.from_numpy(root), shape).vertices.numpy()
    assert np.abs(got - (verts_model + transl[:, None]) @ MODEL_TO_WORLD.T).max() < 1e-5
    # the same bodies stood up along z by a +90 degree turn about x, as z-up data sets store them
    rx = roma.rotvec_to_rotmat(torch.tensor([np.pi / 2, 0.0, 0.0])).double()
    pz = poses.copy()
    pz[:, 0] = roma.rotmat_to_rotvec(rx @ roma.rotvec_to_rotmat(torch.from_numpy(poses[:, 0]).double())).numpy()
    vz = smpl.model_frame(torch.from_numpy(pz), shape)[0].numpy() + transl[:, None]
    assert smpl.detect_up_axis(pz, shape) == "z"
    p, root = smpl.from_model_frame(pz, transl, shape, "z")
    got = smpl.forward(torch.from_numpy(p), torch.from_numpy(root), shape).vertices.numpy()
    assert np.abs(got - vz).max() < 1e-4


@pytest.mark.parametrize("kind,joints,after_wrists", [("smplx", 55, "jaw"), ("smplh", 52, "left_index1")])
def test_smplx_and_smplh_full_pose(models, kind, joints, after_wrists):
    b = get_body(f"{kind}:{models / kind}")
    assert len(b.bone_names) == joints and b.bone_names[22] == after_wrists and b.bone_names[-1] == "right_thumb3"
    assert b.bone_parents[b.bone_names.index("left_index1")] == b.bone_names.index("left_wrist")
    g = torch.Generator().manual_seed(2)
    out = b.forward(0.3 * torch.randn(2, joints, 3, generator=g))
    assert out.vertices.shape == (2, b.num_vertices, 3) and out.bone_transforms.shape == (2, joints, 4, 4)
    assert (out.vertices[0] - b.rest_vertices()).norm(dim=-1).max() > 0.05
    with pytest.raises(SkinfreeError, match=r"\(T, %d, 3\)" % joints):
        b.forward(torch.zeros(2, 24, 3))


def test_bad_model_files_are_one_line_errors(tmp_path, models, capsys):
    from skinfree.cli import main

    cases = {
        "missing folder": (f"smpl:{tmp_path / 'nope'}", "does not exist"),
        "no model in folder": (f"smpl:{tmp_path}", "no SMPL model file"),
        "wrong type": (f"smpl:{models / 'smplx' / 'SMPLX_NEUTRAL.npz'}", "55 joints, a SMPL model has 24"),
        "unknown body": ("smpl-ish:/x", "unknown body model"),
    }
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "SMPL_NEUTRAL.npz").write_bytes(b"not a zip")
    cases["corrupt file"] = (f"smpl:{tmp_path / 'bad'}", "not a readable .npz")
    a = make_model_arrays()
    a["shapedirs"] = a["shapedirs"][:100]
    (tmp_path / "dims").mkdir()
    np.savez(tmp_path / "dims" / "SMPL_NEUTRAL.npz", **a)
    cases["wrong dims"] = (f"smpl:{tmp_path / 'dims'}", r"shapedirs must be \(")
    (tmp_path / "keys").mkdir()
    np.savez(tmp_path / "keys" / "SMPL_NEUTRAL.npz", v_template=a["v_template"], f=a["f"])
    cases["missing keys"] = (f"smpl:{tmp_path / 'keys'}", "it lacks shapedirs")
    (tmp_path / "two").mkdir()
    for g in ("MALE", "FEMALE"):
        np.savez(tmp_path / "two" / f"SMPL_{g}.npz", **make_model_arrays())
    cases["ambiguous folder"] = (f"smpl:{tmp_path / 'two'}", "several SMPL models")
    (tmp_path / "evil").mkdir()
    (tmp_path / "evil" / "SMPL_NEUTRAL.pkl").write_bytes(pickle.dumps({"v_template": print}))
    cases["code in a pkl"] = (f"smpl:{tmp_path / 'evil'}", "refused to load builtins.print")
    for what, (spec, msg) in cases.items():
        with pytest.raises(SkinfreeError, match=msg):
            get_body(spec)
        # the CLI says it in one line and exits 2 (no traceback)
        rc = main(["data", "import", "vto", str(tmp_path), "--body", spec, "--out", str(tmp_path / "o")])
        err = capsys.readouterr().err
        assert rc == 2 and err.startswith("error: ") and err.count("\n") == 1 and "Traceback" not in err, what
    assert not (tmp_path / "o").exists()


def test_bad_shapes_and_poses(smpl):
    with pytest.raises(SkinfreeError, match="10 betas"):
        smpl.rest_vertices(np.zeros(3))
    with pytest.raises(SkinfreeError, match="non-finite"):
        smpl.rest_vertices(np.full(10, np.nan))
    with pytest.raises(SkinfreeError, match=r"\(T, 24, 3\)"):
        smpl.forward(torch.zeros(2, 72))
    with pytest.raises(SkinfreeError, match="root_translation"):
        smpl.forward(torch.zeros(2, 24, 3), torch.zeros(3, 3))
