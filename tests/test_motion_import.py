"""Motion-capture import: BVH / AMASS parsing, retargeting onto anny, its measured error, and the CLI."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from skinfree.errors import SkinfreeError
from skinfree.motion import MotionClip, builtin_mocap_names, builtin_mocap_path, import_motion
from skinfree.motion.bvh import parse_bvh_text, read_bvh
from skinfree.motion.importer import MotionImportWarning, load_report, save_imported
from skinfree.motion.retarget import load_joint_map

CLIPS = ["01_01_jumps", "131_01_walk", "131_03_hop"]
DEEPMIMIC = ["humanoid3d_dance_a", "humanoid3d_dance_b", "humanoid3d_jump", "humanoid3d_run", "humanoid3d_walk"]
ACK = ("The data used in this project was obtained from mocap.cs.cmu.edu. "
       "The database was created with funding from NSF EIA-0196217.")


def _import(spec, body, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", MotionImportWarning)
        out = import_motion(spec, body, **kw)
    # built-in clips import without warnings but for the single-frame flips their files hold (131_01's right wrist
    # at 1.97 s, 01_01's calibration T-pose in its first frame) and 131_01's left forearm, which hangs against the
    # hip so that the arm clearance reaches its limit before the gap opens
    other = [str(w.message) for w in caught if "a flip in the file?" not in str(w.message)
             and not ("131_01" in str(w.message) and "reached its 40 deg limit" in str(w.message))]
    assert not other, other
    return out


def _walk_text() -> str:
    return builtin_mocap_path("131_01_walk").read_text()


def _write(tmp_path: Path, name: str, text: str) -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


# ---------------------------------------------------------------- package data, parser


def test_builtin_clips_ship_with_acknowledgement():
    assert builtin_mocap_names() == CLIPS + DEEPMIMIC
    for n in CLIPS + DEEPMIMIC:
        assert builtin_mocap_path(n).is_file()
    readme = builtin_mocap_path(CLIPS[0]).parent / "README.md"
    assert ACK in readme.read_text()


def test_bvh_parser_reads_channel_order_per_joint():
    b = read_bvh(builtin_mocap_path("131_01_walk"))
    assert (b.num_frames, len(b.joints)) == (249, 31)
    assert abs(b.frame_time - 0.0333332) < 1e-9
    j = {x.name: x for x in b.joints}
    assert j["Hips"].channels[:3] == ["Xposition", "Yposition", "Zposition"]
    assert j["LeftKnee"].channels == ["Zrotation", "Yrotation", "Xrotation"]
    assert j["LeftElbow"].channels == ["Zrotation", "Xrotation", "Yrotation"]  # differs in this file
    # local rotation = product in channel order (intrinsic Euler), checked against scipy
    k = b.joint_names.index("LeftElbow")
    start = sum(len(x.channels) for x in b.joints[:k])
    want = Rotation.from_euler("ZXY", b.frames[:5, start:start + 3], degrees=True).as_matrix()
    np.testing.assert_allclose(b.local_rotations()[:5, k], want, atol=1e-12)


@pytest.mark.parametrize(
    "mutate, message",
    [
        (lambda t: "\n".join(t.splitlines()[:-50]), "declares 249 frames but holds 199"),
        (lambda t: t[: len(t) - 200], "truncated"),
        (lambda t: t.replace("MOTION", "MOTON"), "no MOTION section"),
        (lambda t: t.replace("HIERARCHY", "HIERARCHX"), "no HIERARCHY"),
        (lambda t: "MOTION\nFrames: 1\nFrame Time: 0.03\n0 0 0\n", "no HIERARCHY"),
        (lambda t: t.replace("Frames: 249", "Frames: 248"), "declares 248 frames but holds 249"),
        (lambda t: t.replace("Frame Time: 0.0333332", "Frame Time: 0"), "Frame Time must be a positive"),
        (lambda t: t.replace("Yrotation Xrotation", "Yrotation Wrotation", 1), "unknown channel"),
        (lambda t: t.replace("OFFSET 2.49329", "OFFSET abc", 1), "must be a number"),
        (lambda t: "", "empty"),
    ],
)
def test_bad_bvh_is_one_line_error(mutate, message):
    with pytest.raises(SkinfreeError, match=message) as e:
        parse_bvh_text(mutate(_walk_text()), "bad")
    assert "\n" not in str(e.value)


def test_non_finite_channel_is_refused():
    lines = _walk_text().splitlines()
    k = lines.index("MOTION") + 3 + 10  # frame 10
    vals = lines[k].split()
    vals[12] = "nan"
    lines[k] = " ".join(vals)
    msg = r"line 198: frame 10 holds a non-finite value \(nan\) in channel 12 \(joint 'LeftKnee'\)"
    with pytest.raises(SkinfreeError, match=msg):
        parse_bvh_text("\n".join(lines), "bad")


# ---------------------------------------------------------------- retargeting the CMU clips


@pytest.mark.parametrize("name", CLIPS)
@pytest.mark.slow
def test_cmu_clip_retargets_within_aim(body, name):
    clip, rep = _import(name, body, end=2.0)
    assert clip.bone_names == body.bone_names
    assert clip.num_frames == 15 + 61  # 0.5 s ramp + 0..2 s at 30 fps
    # the retargeting itself within aim; the arm-clearance turn on top is bounded and opens its gap
    _, literal = _import(name, body, end=2.0, arm_clearance=0)
    assert literal.median_deg <= 5.0 and literal.p95_deg <= 15.0, literal.format_bones()
    assert rep.median_deg <= 5.0 and max(rep.clearance.max_turn_deg.values()) <= 40.5
    if name == "131_01_walk":  # its left forearm hangs into anny's hip: the turn reaches its limit, and says so
        assert rep.clearance.gap_after_mm["L"] > rep.clearance.gap_before_mm["L"], rep.clearance
        assert any("L arm reached its 40 deg limit" in w for w in rep.warnings)
        assert rep.clearance.gap_after_mm["R"] >= 15.0, rep.clearance
    else:
        assert min(rep.clearance.gap_after_mm.values()) >= 15.0, rep.clearance
    assert rep.format() == f"retarget error: median {rep.median_deg:.1f} deg, p95 {rep.p95_deg:.1f} deg"
    # the required bones are all measured, the limbs by their literal source directions; the trunk, kept at
    # anny's rest placement, in the literal figure only, beside its placement difference
    for b in ("root", "upperleg01.L", "lowerleg01.R", "upperarm01.L", "lowerarm01.R"):
        assert b in rep.per_bone
    assert "spine03" not in rep.per_bone and "spine03" in rep.raw_per_bone and rep.rest_offset_deg["spine03"] < 10
    for b in ("upperleg01.L", "lowerleg01.L"):
        assert rep.raw_per_bone[b][1] <= 1.0
    # arms too, without the arm-clearance turn; and every knee and elbow bends in the source's plane
    for b in ("upperarm01.R", "lowerarm01.R", "upperarm01.L"):
        assert literal.raw_per_bone[b][1] <= 1.0
    assert literal.twist_p95_deg <= 2.0, literal.format_bones()
    assert set(literal.twist_per_bone) == {f"{b}.{s}" for b in ("upperleg01", "lowerleg01", "upperarm01",
                                                                   "lowerarm01") for s in "LR"}
    assert rep.format_twist() == f"twist error: median {rep.twist_median_deg:.1f} deg, p95 {rep.twist_p95_deg:.1f} deg"
    # knees bend as anny's knees do: a hinge about +x on lowerleg01.* (hip flexion is about -x)
    for side in "LR":
        knee = clip.poses[rep.ramp_frames:, body.bone_names.index(f"lowerleg01.{side}")]
        assert np.median(knee[:, 0]) > 0.2 and np.median(np.abs(knee[:, 1:])) < 0.1
    # frame 0 is exactly the rest pose at the origin
    assert not clip.poses[0].any() and not clip.root_translation[0].any()
    # the first mocap frame starts horizontally at the origin, standing near rest height
    first = clip.root_translation[rep.ramp_frames]
    assert np.allclose(first[:2], 0) and abs(first[2]) < 0.05


@pytest.mark.slow
def test_frame0_is_anny_rest_and_ramp_is_smooth(body):
    clip, rep = _import("131_03_hop", body, end=1.0, ramp_s=0.5)
    out = body.forward(torch.as_tensor(clip.poses[:1]), torch.as_tensor(clip.root_translation[:1]))
    torch.testing.assert_close(out.vertices[0], body.rest_vertices(), rtol=0, atol=1e-6)
    # during the ramp each bone turns by small steps only (smoothstep blend, no jump into the mocap)
    r = Rotation.from_rotvec(clip.poses[: rep.ramp_frames + 1].reshape(-1, 3)).as_matrix()
    r = r.reshape(rep.ramp_frames + 1, -1, 3, 3)
    step = Rotation.from_matrix((np.swapaxes(r[:-1], -1, -2) @ r[1:]).reshape(-1, 3, 3)).magnitude()
    total = Rotation.from_rotvec(clip.poses[rep.ramp_frames]).magnitude()
    assert step.max() <= 1.6 * total.max() / rep.ramp_frames + 1e-6


@pytest.mark.parametrize(
    "fps, ramp, frames", [(30, 0.5, 15 + 61), (60, 0.5, 30 + 121), (24, 0.25, 6 + 49), (30, 0, 61)]
)
@pytest.mark.slow
def test_fps_resampling_frame_count(body, fps, ramp, frames):
    clip, rep = _import("131_01_walk", body, fps=fps, start=1.0, end=3.0, ramp_s=ramp)
    assert clip.num_frames == frames and clip.fps == fps and rep.ramp_frames == round(ramp * fps)


def test_resampling_interpolates_between_source_frames(body):
    a, _ = _import("131_01_walk", body, fps=30, start=1.0, end=2.0, ramp_s=0, arm_clearance=0)
    b, _ = _import("131_01_walk", body, fps=60, start=1.0, end=2.0, ramp_s=0, arm_clearance=0)
    np.testing.assert_allclose(b.poses[::2], a.poses, atol=2e-3)  # same instants, same pose
    np.testing.assert_allclose(b.root_translation[::2], a.root_translation, atol=1e-4)
    mid = Rotation.from_rotvec(b.poses[1::2][:5].reshape(-1, 3)).as_matrix()
    lo = Rotation.from_rotvec(a.poses[:5].reshape(-1, 3)).as_matrix()
    assert np.abs(mid - lo).max() < 0.2  # in between, no jump


@pytest.mark.slow
def test_bone_names_accepted_instead_of_body(body):
    clip, _ = _import("131_01_walk", list(body.bone_names), end=1.0)
    assert clip.num_frames == 15 + 31
    with pytest.raises(SkinfreeError, match="not anny's"):
        import_motion("131_01_walk", ["a", "b"], end=1.0)


# ---------------------------------------------------------------- bad inputs to the retargeting


def test_missing_required_joint_is_refused(body, tmp_path):
    p = _write(tmp_path, "noknee.bvh", _walk_text().replace("JOINT LeftKnee", "JOINT LeftKneeX"))
    # no built-in map fits: each one's missing joints are named
    with pytest.raises(SkinfreeError, match=r"no built-in joint map fits .*cmu_131 lacks LeftKnee; .*--map") as e:
        import_motion(p, body, end=1.0)
    assert "\n" not in str(e.value)
    # a map named for it: the joint it lacks
    with pytest.raises(SkinfreeError, match=r"no joint 'LeftKnee'.*'lowerleg01.L'") as e:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            import_motion(p, body, end=1.0, map_path="cmu_131")
    assert "\n" not in str(e.value)


@pytest.mark.slow
def test_uncovered_joint_warns_and_continues(body, tmp_path):
    p = _write(tmp_path, "extra.bvh", _walk_text().replace("JOINT lhand", "JOINT lhandX"))
    with pytest.warns(MotionImportWarning, match="drive nothing: lhandX"):
        clip, rep = import_motion(p, body, end=1.0)
    assert "lhandX" in rep.unmapped and rep.p95_deg <= 15


@pytest.mark.slow
def test_user_map_and_its_errors(body, tmp_path):
    src = builtin_mocap_path("131_01_walk").parent.parent / "maps" / "cmu_131.yaml"
    good = _write(tmp_path, "mine.yaml", src.read_text())
    clip, rep = _import("131_01_walk", body, map_path=good, end=1.0)
    assert rep.map_name == str(good) and rep.p95_deg <= 15

    # a plain mapping is a map too; joints it leaves out warn and drive nothing
    plain = _write(tmp_path, "plain.yaml", "\n".join(f"{s}: {b}" for s, b in load_joint_map(good).joints.items()))
    with pytest.warns(MotionImportWarning, match="drive nothing"):
        import_motion("131_01_walk", body, map_path=plain, end=1.0)

    bad_bone = _write(tmp_path, "bad.yaml", src.read_text().replace("LeftKnee: lowerleg01.L", "LeftKnee: kneecap.L"))
    with pytest.raises(SkinfreeError, match="'kneecap.L', which is not an anny bone"):
        import_motion("131_01_walk", body, map_path=bad_bone, end=1.0)
    no_arm = _write(tmp_path, "noarm.yaml", src.read_text().replace("  LeftElbow: lowerarm01.L\n", ""))
    with pytest.raises(SkinfreeError, match="required anny bone.*lowerarm01.L"):
        import_motion("131_01_walk", body, map_path=no_arm, end=1.0)
    for text, msg in [("[1, 2]", "must be a mapping"), ("a: [b", "not valid YAML"), ("joints: {}", "maps no joints")]:
        with pytest.raises(SkinfreeError, match=msg):
            import_motion("131_01_walk", body, map_path=_write(tmp_path, "x.yaml", text), end=1.0)
    with pytest.raises(SkinfreeError, match="does not exist"):
        import_motion("131_01_walk", body, map_path=tmp_path / "nope.yaml")


@pytest.mark.parametrize(
    "kw, message",
    [
        (dict(end=0.3), "shorter than the 0.5 s ramp"),
        (dict(start=1.0, end=1.0), "is empty"),
        (dict(start=2.0, end=1.0), "is empty"),
        (dict(end=100.0), "past the end"),
        (dict(start=-1.0), "outside"),
        (dict(end=2.0, ramp_s=-1), "non-negative"),
        (dict(end=2.0, fps=0), "fps must be a positive"),
    ],
)
def test_bad_window_is_refused(body, kw, message):
    with pytest.raises(SkinfreeError, match=message):
        import_motion("131_01_walk", body, **kw)


def test_unknown_source_is_refused(body, tmp_path):
    with pytest.raises(SkinfreeError, match="neither a motion file nor a built-in"):
        import_motion("no_such_clip", body)
    with pytest.raises(SkinfreeError, match="does not exist"):
        import_motion(tmp_path / "missing.bvh", body)


# ---------------------------------------------------------------- AMASS


def _amass(tmp_path: Path, yaw_deg: float = 0.0, width: int = 156, t: int = 60, knee: float = 1.2) -> Path:
    poses = np.zeros((t, width))
    # AMASS stands SMPL's y-up body up in its z-up world with a +90 degree turn about x
    root = Rotation.from_rotvec([0, 0, np.radians(yaw_deg)]) * Rotation.from_rotvec([np.pi / 2, 0, 0])
    poses[:, :3] = root.as_rotvec()
    poses[:, 4 * 3] = np.linspace(0, knee, t)  # left knee (SMPL joint 4) flexes about its +x
    trans = np.zeros((t, 3))
    trans[:, 2] = 0.95
    fwd = root.apply([0, 0, 1.0])  # walking forward
    trans += np.linspace(0, 0.5, t)[:, None] * fwd
    p = tmp_path / f"amass_{yaw_deg:g}_{width}.npz"
    np.savez(p, poses=poses, trans=trans, mocap_framerate=np.array(60.0), betas=np.zeros(16),
             gender=np.array("neutral"))
    return p


def test_amass_knee_bends_the_right_way(body, tmp_path):
    clip, rep = _import(_amass(tmp_path), body, fps=30)
    assert clip.num_frames == 15 + 30 and rep.map_name == "smpl"
    assert rep.median_deg <= 5 and rep.p95_deg <= 15
    i = body.bone_names.index
    # anny's own sign convention: knee flexion is about +x on lowerleg01.*
    knee = clip.poses[-1, i("lowerleg01.L")]
    assert knee[0] > 1.0 and abs(knee[1]) < 0.2 and abs(knee[2]) < 0.2
    h = body.forward(torch.as_tensor(clip.poses[-1:]), torch.as_tensor(clip.root_translation[-1:])).bone_transforms
    h = h[0, :, :3, 3].numpy()
    shin_l = h[i("foot.L")] - h[i("lowerleg01.L")]
    shin_r = h[i("foot.R")] - h[i("lowerleg01.R")]
    assert shin_l[1] > 0.8 * np.linalg.norm(shin_l)  # the foot swings back (+y: the body faces -y)
    assert shin_r[2] < -0.95 * np.linalg.norm(shin_r)  # the other leg stays straight
    # walking forward = towards -y, starting at the origin; the heading comes from the rest skeleton's hip line, and
    # SMPL's hip joints lie 3 mm apart in depth over 138 mm: 1.25 degrees, 1.1 cm sideways over the 0.5 m walked
    assert clip.root_translation[-1, 1] < -0.4 and abs(clip.root_translation[-1, 0]) < 0.015


def test_amass_heading_is_normalised(body, tmp_path):
    a, _ = _import(_amass(tmp_path, 0.0), body)
    b, _ = _import(_amass(tmp_path, 90.0), body)
    np.testing.assert_allclose(a.poses, b.poses, atol=1e-4)
    np.testing.assert_allclose(a.root_translation, b.root_translation, atol=1e-4)


def test_amass_wrong_width_is_refused(body, tmp_path):
    msg = r"poses must be \(T, K\) with K one of .*156 \(SMPL-H\).*got shape \(60, 100\)"
    with pytest.raises(SkinfreeError, match=msg):
        import_motion(_amass(tmp_path, width=100), body)
    p = tmp_path / "notrans.npz"
    np.savez(p, poses=np.zeros((5, 156)), trans=np.zeros((4, 3)), mocap_framerate=60.0)
    with pytest.raises(SkinfreeError, match="trans must be"):
        import_motion(p, body)


# ---------------------------------------------------------------- saving, CLI


@pytest.mark.slow
def test_saved_clip_loads_and_keeps_its_report(body, tmp_path):
    clip, rep = _import("131_01_walk", body, end=1.0)
    p = save_imported(clip, rep, tmp_path / "walk.npz")
    back = MotionClip.load(p)
    np.testing.assert_array_equal(back.poses, clip.poses)
    assert back.fps == 30 and back.name == "131_01_walk"
    r2 = load_report(p)
    assert r2.format() == rep.format() and r2.per_bone.keys() == rep.per_bone.keys()


def _err_line(capsys) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


@pytest.mark.slow
def test_cli_import_info_preview(body, tmp_path, capsys):
    from skinfree.cli import main

    out = tmp_path / "walk.npz"
    assert main(["motion", "import", "131_01_walk", "--out", str(out), "--end", "2.0", "--fps", "30"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert lines[-2].startswith("retarget error: median ") and lines[-2].endswith(" deg")
    assert lines[-1].startswith("twist error: median ") and lines[-1].endswith(" deg")
    assert MotionClip.load(out).num_frames == 76

    assert main(["motion", "info", str(out)]) == 0
    got = capsys.readouterr()
    info = got.out
    assert "frames: 76" in info and "fps: 30" in info and "131_01_walk.bvh" in info
    assert any(ln.startswith("retarget error: median ") for ln in info.splitlines())
    assert any(ln.startswith("twist error: median ") for ln in info.splitlines())
    assert "warning: 131_01_walk: joint 'RightWrist' (anny wrist.R) turns up to 107 deg in one frame" in got.err

    # a mocap file is described, retargeted and measured
    assert main(["motion", "info", str(builtin_mocap_path("01_01_jumps")), "--end", "1", "--arm-clearance", "0"]) == 0
    got = capsys.readouterr()
    info = got.out
    assert "frames: 688" in info and "cmu_motionbuilder" in info and "twist error: median" in info
    assert "'LeftForeArm' (anny lowerarm01.L) turns up to 175 deg in one frame at clip frames 15-16" in got.err
    assert main(["motion", "info", str(_amass(tmp_path))]) == 0
    assert "SMPL-H" in capsys.readouterr().out

    assert main(["motion", "preview", str(out), "--out", str(tmp_path / "pv"), "--frame", "40"]) == 0
    png = tmp_path / "pv" / "131_01_walk.png"
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


@pytest.mark.slow
def test_cli_bad_input_exits_2_and_writes_nothing(body, tmp_path, capsys):
    from skinfree.cli import main

    bad = _write(tmp_path, "cut.bvh", "\n".join(_walk_text().splitlines()[:-10]))
    out = tmp_path / "clip.npz"
    assert main(["motion", "import", str(bad), "--out", str(out)]) == 2
    assert "declares 249 frames" in _err_line(capsys)
    assert not out.exists() and not list(tmp_path.glob(".clip.npz*"))
    assert main(["motion", "import", "131_01_walk", "--out", str(out), "--end", "0.2"]) == 2
    assert "shorter than" in _err_line(capsys)
    assert main(["motion", "import", "131_01_walk", "--out", str(tmp_path / "clip.txt")]) == 2
    _err_line(capsys)
    assert main(["motion", "info", str(tmp_path / "nothing.npz")]) == 2
    _err_line(capsys)
    assert main(["motion", "preview", "131_01_walk", "--end", "1", "--out", str(tmp_path), "--frame", "999"]) == 2
    assert "frame 999 does not exist" in _err_line(capsys)
    assert not out.exists()


@pytest.mark.slow
def test_predict_resolve_motion_accepts_mocap(body):
    from skinfree.pipeline.predict import resolve_motion

    m, gt, shape, tpl = resolve_motion("131_01_walk", None, body, 60, 30.0)
    assert m.bone_names == body.bone_names and gt is None and m.num_frames == 60  # --frames is honoured
    w, *_ = resolve_motion("131_01_walk@2-4", None, body, 60, 30.0)  # a window sets its own length
    assert w.num_frames == 15 + 61
    m2, *_ = resolve_motion("walk_01", None, body, 20, 30.0)  # generators still work
    assert m2.num_frames == 20


# ---------------------------------------------------------------- ramp continuity, arm clearance

def _body_speed(body, clip, lo, hi):
    """(hi-lo-1,) largest vertex speed, m/s, between consecutive frames lo..hi in the root's travelling frame."""
    out = body.forward(torch.as_tensor(clip.poses[lo:hi]), torch.as_tensor(clip.root_translation[lo:hi]))
    v = out.vertices.numpy() - np.pad(clip.root_translation[lo:hi, None, :2], ((0, 0), (0, 0), (0, 1)))
    return np.linalg.norm(np.diff(v, axis=0), axis=-1).max(1) * clip.fps


def test_ramp_runs_on_into_the_window_without_a_jump_in_speed(body):
    """The ramp plays the source's own lead-in faded in from rest: the limbs and the root reach the window
    at the speed they have in it (a blend to the window's first pose arrived at rest, then jumped from
    0.2 to 2.6 m/s of leg swing in one frame of this walk, and a 1 m/s root start in one frame)."""
    clip, rep = _import("131_01_walk", body, start=4.5, end=5.5, ramp_s=0.5, arm_clearance=0)
    n = rep.ramp_frames
    sp = _body_speed(body, clip, n - 4, n + 4)
    assert sp.max() / sp.min() < 2.0, sp  # measured 0.22 -> 2.59 m/s at the join before
    v = np.linalg.norm(np.diff(clip.root_translation[:, :2], axis=0), axis=1) * clip.fps
    assert v[0] < 0.1 and abs(v[n] - v[n - 1]) < 0.15, v[n - 3 : n + 3]  # starts at rest, no step into walking
    acc = np.abs(np.diff(v[:n])) * clip.fps
    assert acc.max() < 6.0  # m/s^2 (the one-frame start was 30)


@pytest.mark.slow
def test_arm_clearance_opens_a_gap_between_forearm_and_hip(body):
    """On anny, CMU 131's left forearm lies 1 mm from the hip while walking; the clearance step turns the
    upper arm until the gap is open, leaving frame 0 at rest and the legs untouched."""
    raw, _ = _import("131_01_walk", body, start=4.5, end=6.0, ramp_s=0.5, arm_clearance=0)
    clip, rep = _import("131_01_walk", body, start=4.5, end=6.0, ramp_s=0.5, arm_clearance=0.02)
    c = rep.clearance
    assert c.gap_before_mm["L"] < 5.0 and c.gap_after_mm["L"] > 15.0, c
    assert 0 < c.max_turn_deg["L"] <= 40.0 and c.frames_changed["L"] > 0
    assert not clip.poses[0].any()
    legs = [body.bone_names.index(b) for b in ("upperleg01.L", "lowerleg01.R", "root")]
    np.testing.assert_array_equal(clip.poses[:, legs], raw.poses[:, legs])
    assert rep.median_deg <= 5.0 and rep.p95_deg <= 20.0, rep.format_bones(5)
