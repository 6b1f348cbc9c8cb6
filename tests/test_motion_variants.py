"""Mirrored and time-scaled motion capture (``~mirror``, ``~speed<f>``)."""

from __future__ import annotations

import warnings
from dataclasses import replace

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from skinfree.data.generate import Plan, clip_motion, motion_record
from skinfree.data.presets import get_preset
from skinfree.errors import SkinfreeError
from skinfree.motion import import_motion
from skinfree.motion.importer import MotionImportWarning, is_mocap_source, load_source
from skinfree.motion.retarget import forward_kinematics
from skinfree.motion.variants import mirror_partners, mirror_source, speed_source, split_variant

REFLECT = np.array([-1.0, 1.0, 1.0])


def test_partners_pair_every_naming_style():
    names = ["Hips", "LeftUpLeg", "RightUpLeg", "LHipJoint", "RHipJoint", "lhand", "rhand", "left_hip",
             "right_hip", "L_Knee", "R_Knee", "Spine", "lowerback"]
    p = mirror_partners(names)
    pairs = {names[i]: names[j] for i, j in enumerate(p)}
    assert pairs["LeftUpLeg"] == "RightUpLeg" and pairs["RHipJoint"] == "LHipJoint" and pairs["rhand"] == "lhand"
    assert pairs["left_hip"] == "right_hip" and pairs["L_Knee"] == "R_Knee"
    # midline joints, including names that merely start with l or r, are their own partners
    assert pairs["Hips"] == "Hips" and pairs["lowerback"] == "lowerback" and pairs["Spine"] == "Spine"


@pytest.mark.parametrize("name", ["humanoid3d_walk", "131_01_walk"])
def test_mirror_reflects_every_joint_onto_its_partner(name):
    src = load_source(name)
    mir = load_source(f"{name}~mirror")
    assert mir.name == f"{name}~mirror" and mir.fps == src.fps
    p = mirror_partners(src.joint_names)
    _, x = forward_kinematics(src.parents, src.local_rotations, src.local_translations)
    _, xm = forward_kinematics(mir.parents, mir.local_rotations, mir.local_translations)
    np.testing.assert_allclose(xm[:, p] * REFLECT, x, atol=1e-9)
    assert np.abs(x[:, :, 0]).max() > 0.05  # the check is not trivially about a still midline
    twice = mirror_source(mir)
    np.testing.assert_allclose(twice.local_rotations, src.local_rotations, atol=1e-12)
    np.testing.assert_allclose(twice.local_translations, src.local_translations, atol=1e-12)


def test_asymmetric_skeleton_is_refused():
    src = load_source("humanoid3d_walk")
    parents = list(src.parents)
    k = src.joint_names.index("left_knee")
    parents[k] = src.joint_names.index("right_hip")  # the left knee hangs off the right hip
    with pytest.raises(SkinfreeError, match="not symmetric at joint"):
        mirror_source(replace(src, parents=parents))


def _chamfer_mm(a: np.ndarray, b: np.ndarray) -> float:
    return 500.0 * (cKDTree(b).query(a)[0].mean() + cKDTree(a).query(b)[0].mean())


@pytest.mark.slow
def test_mirrored_clip_poses_anny_as_the_mirror_image(body):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MotionImportWarning)
        clip, rep = import_motion("humanoid3d_dance_a", body, start=0.0, end=1.5)
        mclip, mrep = import_motion("humanoid3d_dance_a~mirror", body, start=0.0, end=1.5)
    assert mclip.name == "humanoid3d_dance_a~mirror" and mclip.num_frames == clip.num_frames
    # the per-bone retarget errors swap sides
    for bone, err in rep.per_bone.items():
        other = bone[:-1] + {"L": "R", "R": "L"}[bone[-1]] if bone[-2:] in (".L", ".R") else bone
        np.testing.assert_allclose(mrep.per_bone[other], err, atol=0.05)
    f = [rep.ramp_frames + 10, clip.num_frames - 1]
    v = body.forward(torch.as_tensor(clip.poses[f]), torch.as_tensor(clip.root_translation[f])).vertices.numpy()
    vm = body.forward(torch.as_tensor(mclip.poses[f]), torch.as_tensor(mclip.root_translation[f])).vertices.numpy()
    for t in range(len(f)):
        mirrored = _chamfer_mm(vm[t], v[t] * REFLECT)
        unmirrored = _chamfer_mm(v[t], v[t] * REFLECT)  # how far from symmetric the pose itself is
        assert mirrored < 1.0 and unmirrored > 4 * mirrored, (t, mirrored, unmirrored)


def test_speed_scales_time_not_poses(body):
    src = load_source("humanoid3d_walk")
    slow = load_source("humanoid3d_walk~speed0.5")
    assert slow.fps == src.fps * 0.5 and slow.duration == pytest.approx(2 * src.duration)
    np.testing.assert_array_equal(slow.local_rotations, src.local_rotations)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MotionImportWarning)
        # arm clearance smooths its turns over time, so it is left out of the comparison
        fast, _ = import_motion("humanoid3d_walk", body, start=0.0, end=1.0, ramp_s=0.0, arm_clearance=0.0)
        half, _ = import_motion("humanoid3d_walk", body, start=0.0, end=2.0, ramp_s=0.0, arm_clearance=0.0,
                                speed=0.5)
    # frame 2k of the half-speed clip is frame k of the original
    np.testing.assert_allclose(half.poses[::2], fast.poses, atol=1e-6)
    np.testing.assert_allclose(half.root_translation[::2], fast.root_translation, atol=1e-9)
    with pytest.raises(SkinfreeError, match="speed factor lies in"):
        speed_source(src, 0.0)


@pytest.mark.parametrize("spec, message", [
    ("humanoid3d_walk~flip", "unknown variant 'flip'"),
    ("humanoid3d_walk~mirror~mirror", "given twice"),
    ("humanoid3d_walk~speed9", "speed factor lies in"),
    ("humanoid3d_walk~speed", "unknown variant"),
    ("~mirror", "no clip before the variant"),
])
def test_bad_variant_is_one_line_error(spec, message):
    with pytest.raises(SkinfreeError, match=message) as e:
        split_variant(spec)
    assert "\n" not in str(e.value)


def test_variant_reads_only_the_last_path_component(tmp_path):
    assert split_variant("/data/~user/walk.bvh~mirror~speed1.25") == ("/data/~user/walk.bvh", True, 1.25)
    assert split_variant("humanoid3d_run") == ("humanoid3d_run", False, 1.0)
    assert is_mocap_source("humanoid3d_run~speed0.8") and not is_mocap_source("walk_00~mirror")
    named = tmp_path / "take~2.bvh"  # a file that exists as named carries no variant
    named.write_text("")
    assert split_variant(named) == (str(named), False, 1.0)


def test_variant_given_as_suffix_and_keyword_is_refused(body):
    with pytest.raises(SkinfreeError, match="not both"):
        import_motion("humanoid3d_walk~mirror", body, mirror=True)


def test_preset_records_and_digests_tell_variants_apart(tmp_path):
    r = motion_record("humanoid3d_walk~mirror~speed0.8@0-1.967")
    assert r["motion"] == "humanoid3d_walk~mirror~speed0.8@0-1.967" and r["source"] == "humanoid3d_walk"
    assert r["mirror"] is True and r["speed"] == 0.8 and r["kind"] == "mocap"
    plain = motion_record("humanoid3d_walk@0-1.967")
    assert "mirror" not in plain and "speed" not in plain  # records of clips as captured are as before
    with pytest.raises(SkinfreeError, match="apply to mocap clips"):
        motion_record("walk_00~mirror")
    saved = tmp_path / "clip.npz"
    saved.write_bytes(b"")
    with pytest.raises(SkinfreeError, match="not to clip.npz"):
        motion_record(f"{saved}~mirror")
    p = get_preset("tiny")
    base = Plan(p).digest()
    p.train_motions = p.train_motions + ["humanoid3d_walk@0-1.967"]
    plain_digest = Plan(p).digest()
    p.train_motions[-1] = "humanoid3d_walk~mirror@0-1.967"
    assert len({base, plain_digest, Plan(p).digest()}) == 3


@pytest.mark.slow
def test_planned_mirror_clip_is_the_mirrored_import(body):
    p = get_preset("tiny")
    p.train_motions = ["humanoid3d_jump~mirror@0-0.5"]
    (info,) = [c for c in Plan(p).clips().values() if c["split"] == "train"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MotionImportWarning)
        clip = clip_motion(info, body)
        ref, _ = import_motion("humanoid3d_jump", body, start=0.0, end=0.5, ramp_s=info["ramp_s"], mirror=True)
    assert clip.name == "humanoid3d_jump~mirror@0-0.5" and clip.num_frames == info["num_frames"]
    np.testing.assert_allclose(clip.poses, ref.poses[: clip.num_frames])
