"""DeepMimic motion files: the reader's axes and hinges, loop closing, bad input, and retargeting onto anny."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from skinfree.errors import SkinfreeError
from skinfree.motion import builtin_mocap_path, import_motion
from skinfree.motion.deepmimic import FRAME_WIDTH, MIN_SECONDS, is_deepmimic_file, read_deepmimic
from skinfree.motion.importer import MotionImportWarning, is_mocap_source, load_source, motion_info
from skinfree.motion.retarget import forward_kinematics

WRAP = ["humanoid3d_walk", "humanoid3d_run", "humanoid3d_jump", "humanoid3d_dance_a", "humanoid3d_dance_b"]


def _rest_frame(knee: float = 0.0) -> list[float]:
    row = [1 / 30, 0.0, 0.85, 0.0] + [1.0, 0.0, 0.0, 0.0] * 3  # dt, root xyz, root / chest / neck quats
    for _side in range(2):
        row += [1.0, 0, 0, 0] + [knee] + [1.0, 0, 0, 0] * 2 + [0.0]  # hip, knee, ankle, shoulder, elbow
    assert len(row) == FRAME_WIDTH
    return row


def _write(tmp_path: Path, frames, loop="none", name="m.txt") -> Path:
    p = tmp_path / name
    p.write_text(json.dumps({"Loop": loop, "Frames": frames}))
    return p


def test_rest_skeleton_axes_and_knee_hinge(tmp_path):
    src = read_deepmimic(_write(tmp_path, [_rest_frame(), _rest_frame(-0.8)]))
    assert src.format == "deepmimic (none)" and src.fps == pytest.approx(30) and src.num_frames == 2
    rest = dict(zip(src.joint_names, src.rest_positions()))
    # ours: z up, facing -y, the body's left at +x
    assert rest["left_hip"][0] > 0.05 > -0.05 > rest["right_hip"][0]
    assert rest["neck"][2] > 0.4 and rest["right_ankle"][2] < -0.8
    assert rest["left_shoulder"][1] > 0  # humanoid3d's shoulders sit a little behind the trunk's line
    g, x = forward_kinematics(src.parents, src.local_rotations, src.local_translations)
    assert np.allclose(x[0, 0], [0, 0, 0.85])
    # a negative knee angle is flexion: the shin swings back (+y), both legs alike
    for side in ("left", "right"):
        shin = x[1, src.joint_names.index(f"{side}_ankle")] - x[1, src.joint_names.index(f"{side}_knee")]
        assert shin[1] > 0.25 and abs(shin[0]) < 1e-9


def test_wrap_clip_is_closed_and_repeated(tmp_path):
    frames = [_rest_frame() for _ in range(11)]
    for k, f in enumerate(frames):
        f[1] = 0.1 * k  # walks 1 m along DeepMimic's +x (its forward) in one cycle
        f[4 + 4 * 3 + 4] = -0.1 * k  # right knee, which misses the loop by 1 rad
    src = read_deepmimic(_write(tmp_path, frames, loop="wrap"))
    cycle = 10
    assert src.num_frames == int(np.ceil(MIN_SECONDS * 30 / cycle)) * cycle + 1
    root = src.local_translations[:, 0]
    # forward is -y in our axes, and each repeat starts where the last one ended
    np.testing.assert_allclose(root[::cycle, 1], -np.arange(len(root[::cycle])), atol=1e-9)
    assert np.all(np.diff(root[:, 1]) < 0)
    # the knee's miss is spread over the cycle: the loop closes, and no step is larger than the motion's own
    k = src.joint_names.index("right_knee")
    angle = np.array([np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)) for r in src.local_rotations[:, k]])
    np.testing.assert_allclose(angle[::cycle], 0.0, atol=1e-9)
    assert np.abs(np.diff(angle)).max() <= 0.1 + 1e-9


@pytest.mark.parametrize("name", WRAP)
def test_builtin_wrap_clips_have_no_jump_at_the_seams(name):
    src = load_source(name)
    assert src.format == "deepmimic (wrap)" and src.duration >= MIN_SECONDS
    cycle = len(json.loads(builtin_mocap_path(name).read_text())["Frames"]) - 1
    step = np.linalg.norm(np.diff(src.local_rotations, axis=0), axis=(-2, -1))  # (T-1, J) per frame and joint
    # each joint's step across the seam is no larger than its 95th-percentile step inside the cycle (read as
    # shipped, the seams reach 1.9-7x: walk's right shoulder misses by 29 degrees)
    seam, inside = step[cycle - 1], np.percentile(step[: cycle - 1], 95, axis=0)
    assert np.all(seam <= inside + 1e-9), (seam / inside).max()
    np.testing.assert_allclose(step[cycle - 1 + cycle], seam, atol=1e-9)  # every repeat alike


@pytest.mark.parametrize("mutate, message", [
    (lambda d: d.update(Frames=[[0.0] * 10, [0.0] * 10]), "rows of 44 numbers"),
    (lambda d: d.update(Frames=d["Frames"][:1]), "at least 2 rows"),
    (lambda d: d.update(Loop="bounce"), "'Loop' must be"),
    (lambda d: d["Frames"][0].__setitem__(0, 0.1), "evenly spaced"),
    (lambda d: d["Frames"][1].__setitem__(2, float("nan")), "non-finite"),
    (lambda d: d["Frames"][0].__setitem__(slice(4, 8), [0, 0, 0, 0]), "zero quaternion"),
    (lambda d: d.update(Frames="none"), "rows of 44 numbers"),
])
def test_bad_file_is_one_line_error(tmp_path, mutate, message):
    doc = {"Loop": "none", "Frames": [_rest_frame(), _rest_frame(), _rest_frame()]}
    mutate(doc)
    p = tmp_path / "bad.txt"
    p.write_text(json.dumps(doc))
    with pytest.raises(SkinfreeError, match=message) as e:
        read_deepmimic(p)
    assert "\n" not in str(e.value)


def test_other_text_files_are_not_taken_for_motions(tmp_path):
    notes = tmp_path / "notes.txt"
    notes.write_text("not json")
    other = tmp_path / "cfg.json"
    other.write_text('{"a": 1}')
    assert not is_deepmimic_file(notes) and not is_deepmimic_file(other) and not is_mocap_source(notes)
    assert is_mocap_source(_write(tmp_path, [_rest_frame(), _rest_frame()]))
    with pytest.raises(SkinfreeError, match="not a DeepMimic motion"):
        read_deepmimic(other)


@pytest.mark.slow
def test_builtin_walk_retargets_and_walks_forward(body):
    with warnings.catch_warnings():
        warnings.simplefilter("error", MotionImportWarning)
        clip, rep = import_motion("humanoid3d_walk", body, end=2.0)
    assert rep.map_name == "deepmimic" and clip.num_frames == 15 + 61
    assert rep.median_deg <= 5.0 and rep.p95_deg <= 15.0, rep.format_bones()
    # about 1 m/s towards -y (the body's front), upright
    travel = clip.root_translation[-1] - clip.root_translation[rep.ramp_frames]
    assert -1.3 * 2 < travel[1] < -0.7 * 2 and abs(travel[0]) < 0.3
    out = body.forward(torch.as_tensor(clip.poses[-1:]), torch.as_tensor(clip.root_translation[-1:]))
    v = out.vertices[0].numpy()
    assert v[:, 2].max() - v[:, 2].min() > 1.4  # still standing
    # the knees bend the way anny's do (+x on lowerleg01.*) at some point of the stride
    i = body.bone_names.index
    for side in "LR":
        assert clip.poses[rep.ramp_frames:, i(f"lowerleg01.{side}"), 0].max() > 0.5


def test_motion_info_names_the_format():
    lines = motion_info("humanoid3d_run")
    assert "format: deepmimic (wrap)" in lines and any("deepmimic" in ln and "map" in ln for ln in lines), lines
