"""Retargeting from the rigs of other tools: BVH files written here from known anny poses, in the skeletons,
rest poses, axes, units and channel orders of Mixamo, Daz/Poser, Character Creator / iClone and SMPL-named
exports, are imported and compared with the poses they were written from (limb direction and twist within 5
degrees); plus the error report, the built-in map choice and bad input."""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from skinfree.errors import SkinfreeError
from skinfree.motion import import_motion
from skinfree.motion.bvh import BVH_TO_WORLD
from skinfree.motion.clearance import ArmClearance
from skinfree.motion.importer import MotionImportWarning
from skinfree.motion.joint_maps import load_joint_map
from skinfree.motion.retarget_report import clearance_warnings
from skinfree.motion.target import anny_rest, posed_bones

FPS = 30.0
LIMB_BONES = [f"{b}.{s}" for s in "LR" for b in ("upperleg01", "lowerleg01", "upperarm01", "lowerarm01")]
_TAIL = {"upperleg01": "lowerleg01", "lowerleg01": "foot", "upperarm01": "lowerarm01", "lowerarm01": "wrist"}


# ---------------------------------------------------------------- known anny poses


def _rv(axis, deg) -> np.ndarray:
    a = np.asarray(axis, np.float64)
    return a / np.linalg.norm(a) * np.radians(deg)


def _known_poses(body, n: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """(n, B, 3) local-ref poses and (n, 3) root translation: walking-like hips, knees bending 10-95 deg
    about +x, elbows 20-100 deg forward, thighs and upper arms twisting about their own axes, a turning root."""
    names, heads = body.bone_names, anny_rest(body).heads
    i = names.index
    s = np.linspace(0.0, 1.0, n)
    p = np.zeros((n, len(names), 3))
    for k, u in enumerate(s):
        p[k, i("root")] = Rotation.from_rotvec(_rv([0, 0, 1], 35 * u)).as_rotvec() if u else 0.0
        p[k, i("spine02")] = _rv([1, 0.2, 0], 12 * u + 1e-6)
        p[k, i("neck01")] = _rv([1, 0, 0.3], 8 * u + 1e-6)
        for side, sign in (("L", 1.0), ("R", -1.0)):
            ph = u if side == "L" else 1 - u
            thigh = heads[i(f"lowerleg01.{side}")] - heads[i(f"upperleg01.{side}")]
            hip = Rotation.from_rotvec(_rv([-1, 0, 0.2 * sign], 10 + 50 * ph))
            p[k, i(f"upperleg01.{side}")] = (hip * Rotation.from_rotvec(_rv(thigh, sign * 25 * ph))).as_rotvec()
            p[k, i(f"lowerleg01.{side}")] = _rv([1, 0, 0], 10 + 85 * ph)
            p[k, i(f"foot.{side}")] = _rv([1, 0, 0], 10 * ph + 1e-6)
            arm = heads[i(f"lowerarm01.{side}")] - heads[i(f"upperarm01.{side}")]
            swing = Rotation.from_rotvec(_rv([1, 0, 0], 40 * ph - 20))
            p[k, i(f"upperarm01.{side}")] = (swing * Rotation.from_rotvec(_rv(arm, -sign * 30 * ph))).as_rotvec()
            hinge = np.cross(arm / np.linalg.norm(arm), [0.0, -1.0, 0.0])  # the elbow swings the forearm forward
            p[k, i(f"lowerarm01.{side}")] = _rv(hinge, 20 + 80 * ph)
            p[k, i(f"clavicle.{side}")] = _rv([0, 1, 0], sign * 5 * ph + 1e-6)
    trans = np.zeros((n, 3))
    trans[:, 1] = -0.8 * s  # walks towards -y, its front
    trans[:, 2] = -0.03 * np.sin(np.pi * s)
    return p, trans


def _t_pose(body) -> np.ndarray:
    """(B, 3) anny's pose with both upper arms raised to the horizontal (a T-pose)."""
    names, heads = body.bone_names, anny_rest(body).heads
    p = np.zeros((len(names), 3))
    for side in "LR":
        a = heads[names.index(f"lowerarm01.{side}")] - heads[names.index(f"upperarm01.{side}")]
        h = np.array([a[0], a[1], 0.0])
        axis = np.cross(a, h)
        p[names.index(f"upperarm01.{side}")] = _rv(axis, np.degrees(np.arccos(a @ h / np.linalg.norm(a) / np.linalg.norm(h))))
    return p


# ---------------------------------------------------------------- rigs and their BVH files


@dataclass
class Rig:
    """A rig: joints (name, parent, anny bone it stands for or None, where it sits), its rest pose, axes,
    units and channel order, and the built-in rotations of its joints' frames (zero pose vs rest pose).

    A joint's place is an anny bone (its head), or ``("mid", bone_a, bone_b, f, dz)`` (from a's head towards
    b's by f, dz metres lower), or ``("at", bone, dx, dy, dz)``."""

    name: str
    joints: list[tuple[str, str | None, str | None, object]]
    rest: str = "A"  # "A": anny's rest pose, "T": arms horizontal
    up: str = "y"  # the file's up axis ("y": BVH's own; "z": stands along the file's z, facing its +y)
    units: float = 1.0  # file units per metre
    order: str = "ZXY"
    builtin: dict[str, np.ndarray] = field(default_factory=dict)  # joint -> world rotation of its frame at rest


def _mixamo() -> Rig:
    m = "mixamorig:"
    j = [(m + "Hips", None, "root", "root"), (m + "Spine", m + "Hips", "spine04", "spine04"),
         (m + "Spine1", m + "Spine", "spine02", "spine02"), (m + "Spine2", m + "Spine1", "spine01", "spine01"),
         (m + "Neck", m + "Spine2", "neck01", "neck01"), (m + "Head", m + "Neck", "head", "head"),
         (m + "HeadTop_End", m + "Head", None, ("at", "head", 0, 0, 0.18))]
    for s, side in (("Left", "L"), ("Right", "R")):
        j += [(m + s + "Shoulder", m + "Spine2", "clavicle." + side, "clavicle." + side),
              (m + s + "Arm", m + s + "Shoulder", "upperarm01." + side, "upperarm01." + side),
              (m + s + "ForeArm", m + s + "Arm", "lowerarm01." + side, "lowerarm01." + side),
              (m + s + "Hand", m + s + "ForeArm", "wrist." + side, "wrist." + side),
              (m + s + "HandMiddle1", m + s + "Hand", None, "finger3-1." + side),
              (m + s + "UpLeg", m + "Hips", "upperleg01." + side, "upperleg01." + side),
              (m + s + "Leg", m + s + "UpLeg", "lowerleg01." + side, "lowerleg01." + side),
              (m + s + "Foot", m + s + "Leg", "foot." + side, "foot." + side),
              (m + s + "ToeBase", m + s + "Foot", None, "toe3-1." + side)]
    return Rig("mixamo", j, rest="T", units=100.0, order="ZXY")


def _daz() -> Rig:
    j = [("hip", None, "root", "root"), ("abdomen", "hip", "spine04", "spine04"),
         ("chest", "abdomen", "spine02", "spine02"), ("neck", "chest", "neck01", "neck01"),
         ("head", "neck", "head", "head")]
    builtin = {}
    for s, side in (("l", "L"), ("r", "R")):
        j += [(s + "Collar", "chest", "clavicle." + side, "clavicle." + side),
              (s + "Shldr", s + "Collar", "upperarm01." + side, "upperarm01." + side),
              (s + "ForeArm", s + "Shldr", "lowerarm01." + side, "lowerarm01." + side),
              (s + "Hand", s + "ForeArm", "wrist." + side, "wrist." + side),
              # the buttock sits between the hip and the thigh, its frame turned: an intermediate joint
              (s + "Buttock", "hip", None, ("mid", "root", "upperleg01." + side, 0.6, 0.03)),
              (s + "Thigh", s + "Buttock", "upperleg01." + side, "upperleg01." + side),
              (s + "Shin", s + "Thigh", "lowerleg01." + side, "lowerleg01." + side),
              (s + "Foot", s + "Shin", "foot." + side, "foot." + side),
              (s + "Toe", s + "Foot", None, "toe3-1." + side)]
        sg = 1.0 if s == "l" else -1.0  # mirror images
        builtin[s + "Buttock"] = Rotation.from_rotvec(_rv([0.3, sg, 0.2 * sg], 25)).as_matrix()
    return Rig("daz_poser", j, rest="A", units=1.0, order="ZYX", builtin=builtin)


def _character_creator(zero_is_rest: bool = False) -> Rig:
    """A CC / iClone rig: RL_BoneRoot on the floor above the hip, a pelvis joint, twist bones, centimetres,
    z-up, and (unless ``zero_is_rest``) an all-zero pose with the limbs pointing up and the collars turned."""
    c = "CC_Base_"
    j = [("RL_BoneRoot", None, None, ("at", "root", 0, 0, -0.95)), (c + "Hip", "RL_BoneRoot", "root", "root"),
         (c + "Pelvis", c + "Hip", None, "root"), (c + "Waist", c + "Hip", "spine04", "spine04"),
         (c + "Spine01", c + "Waist", "spine02", "spine02"), (c + "Spine02", c + "Spine01", "spine01", "spine01"),
         (c + "NeckTwist01", c + "Spine02", "neck01", "neck01"), (c + "NeckTwist02", c + "NeckTwist01", "neck02", "neck02"),
         (c + "Head", c + "NeckTwist02", "head", "head")]
    builtin = {}
    for side in "LR":
        p = f"{c}{side}_"
        j += [(p + "Clavicle", c + "Spine02", "clavicle." + side, "clavicle." + side),
              (p + "Upperarm", p + "Clavicle", "upperarm01." + side, "upperarm01." + side),
              (p + "UpperarmTwist01", p + "Upperarm", None, "upperarm01." + side),
              (p + "Forearm", p + "Upperarm", "lowerarm01." + side, "lowerarm01." + side),
              (p + "ForearmTwist01", p + "Forearm", None, ("mid", "lowerarm01." + side, "wrist." + side, 0.5, 0)),
              (p + "Hand", p + "Forearm", "wrist." + side, "wrist." + side),
              (p + "Mid1", p + "Hand", None, "finger3-1." + side),
              (p + "Thigh", c + "Pelvis", "upperleg01." + side, "upperleg01." + side),
              (p + "ThighTwist01", p + "Thigh", None, "upperleg01." + side),
              (p + "ThighTwist02", p + "Thigh", None, ("mid", "upperleg01." + side, "lowerleg01." + side, 0.5, 0)),
              (p + "Calf", p + "Thigh", "lowerleg01." + side, "lowerleg01." + side),
              (p + "CalfTwist01", p + "Calf", None, "lowerleg01." + side),
              (p + "Foot", p + "Calf", "foot." + side, "foot." + side),
              (p + "ToeBase", p + "Foot", None, "toe3-1." + side)]
        if not zero_is_rest:  # the rig's own bone frames: legs and arms point up in its zero pose
            sg = 1.0 if side == "L" else -1.0
            legs = Rotation.from_rotvec(_rv([1, 0.1 * sg, 0.2], 172)) * Rotation.from_rotvec(_rv([0, 0, 1], 60 * sg))
            arms = Rotation.from_rotvec(_rv([0.2, 1, 0.1], -140 * sg)) * Rotation.from_rotvec(_rv([1, 0, 0], 70))
            for k in ("Thigh", "Calf", "Foot", "ToeBase"):
                builtin[p + k] = legs.as_matrix()
            for k in ("Upperarm", "Forearm", "Hand", "Mid1"):
                builtin[p + k] = arms.as_matrix()
            builtin[p + "Clavicle"] = Rotation.from_rotvec(_rv([0, 0.3, 1], 90 * sg)).as_matrix()
    return Rig("character_creator", j, rest="A", up="z", units=100.0, order="XYZ", builtin=builtin)


def _smpl_bvh() -> Rig:
    j = [("Pelvis", None, "root", "root"), ("Spine1", "Pelvis", "spine04", "spine04"),
         ("Spine2", "Spine1", "spine02", "spine02"), ("Spine3", "Spine2", "spine01", "spine01"),
         ("Neck", "Spine3", "neck01", "neck01"), ("Head", "Neck", "head", "head")]
    for side in "LR":
        j += [(f"{side}_Collar", "Spine3", "clavicle." + side, "clavicle." + side),
              (f"{side}_Shoulder", f"{side}_Collar", "upperarm01." + side, "upperarm01." + side),
              (f"{side}_Elbow", f"{side}_Shoulder", "lowerarm01." + side, "lowerarm01." + side),
              (f"{side}_Wrist", f"{side}_Elbow", "wrist." + side, "wrist." + side),
              (f"{side}_Hip", "Pelvis", "upperleg01." + side, "upperleg01." + side),
              (f"{side}_Knee", f"{side}_Hip", "lowerleg01." + side, "lowerleg01." + side),
              (f"{side}_Ankle", f"{side}_Knee", "foot." + side, "foot." + side),
              (f"{side}_Foot", f"{side}_Ankle", None, "toe3-1." + side)]
    return Rig("smpl_bvh", j, rest="T", units=1.0, order="ZYX")


def _place(spec, heads: np.ndarray, names: list[str]) -> np.ndarray:
    if isinstance(spec, str):
        return heads[names.index(spec)]
    if spec[0] == "mid":
        _, a, b, f, dz = spec
        return heads[names.index(a)] + f * (heads[names.index(b)] - heads[names.index(a)]) - [0, 0, dz]
    _, a, dx, dy, dz = spec
    return heads[names.index(a)] + [dx, dy, dz]


def _euler(r: np.ndarray, order: str) -> np.ndarray:
    return Rotation.from_matrix(r.reshape(-1, 3, 3)).as_euler(order, degrees=True).reshape(*r.shape[:-2], 3)


def write_rig_bvh(body, rig: Rig, path: Path, poses: np.ndarray, trans: np.ndarray,
                  rest_first: bool = False) -> Path:
    """Write ``poses`` (T, B, 3) / ``trans`` (T, 3) of anny as a BVH of ``rig`` (``rest_first``: frame 0 is
    the rig's rest pose)."""
    names = list(body.bone_names)
    rest = anny_rest(body)
    rest_pose = _t_pose(body) if rig.rest == "T" else np.zeros((len(names), 3))
    if rest_first:
        poses, trans = np.concatenate([rest_pose[None], poses]), np.concatenate([np.zeros((1, 3)), trans])
    heads_r, rots_r = (a[0] for a in posed_bones(body, rest_pose[None], np.zeros((1, 3)), rest))
    heads, rots = posed_bones(body, poses, trans, rest)
    # ours = axes @ file: y-up files as BVH reads them; z-up files stand along their z, facing their +y
    axes = BVH_TO_WORLD if rig.up == "y" else Rotation.from_rotvec([0, 0, np.pi]).as_matrix()
    idx = {n: k for k, (n, *_) in enumerate(rig.joints)}
    x_rest = np.stack([_place(spec, heads_r, names) for *_, spec in rig.joints])
    e = np.stack([rig.builtin.get(n, np.eye(3)) for n, *_ in rig.joints])
    t = len(poses)
    g = np.empty((t, len(rig.joints), 3, 3))  # world rotations of the joints' frames (ours)
    for k, (n, parent, bone, _) in enumerate(rig.joints):
        if bone is not None:  # the anny bone's turn from the rig's rest pose, applied to the joint's frame
            g[:, k] = rots[:, names.index(bone)] @ rots_r[names.index(bone)].T @ e[k]
        else:  # intermediate joints are rigid in their parent
            g[:, k] = e[k] if parent is None else g[:, idx[parent]] @ e[idx[parent]].T @ e[k]
    x = _positions(rig, g, e, x_rest, heads, names)
    # a leaf's End Site carries its bone on by 5 cm (file axes and units, in its own frame)
    tips = {n: axes.T @ e[k].T @ (0.05 * _unit(x_rest[k] - x_rest[idx[p]])) * rig.units
            for k, (n, p, *_) in enumerate(rig.joints) if p is not None}
    lines, values = ["HIERARCHY"], [[] for _ in range(t)]
    for k in _depth_first(rig):
        n, parent, bone, _ = rig.joints[k]
        depth = _depth(rig, k)
        pad = "  " * depth
        while len(lines) > 1 and _open_depth(lines) >= depth:
            _close(lines, rig, tips)
        p = None if parent is None else idx[parent]
        off = np.zeros(3) if p is None else e[p].T @ (x_rest[k] - x_rest[p])
        moves = p is None or bone == "root"  # the root and the joint standing for anny's root carry positions
        lines += [f"{pad}{'ROOT' if p is None else 'JOINT'} {n}", f"{pad}{{",
                  f"{pad}  OFFSET " + " ".join(f"{v:.6f}" for v in axes.T @ off * rig.units),
                  f"{pad}  CHANNELS {6 if moves else 3} " + ("Xposition Yposition Zposition " if moves else "")
                  + " ".join(f"{a}rotation" for a in rig.order)]
        local = g[:, k] if p is None else np.swapaxes(g[:, p], -1, -2) @ g[:, k]
        ang = _euler(axes.T @ local @ axes, rig.order)
        pos = x[:, k] if p is None else np.einsum("tba,tb->ta", g[:, p], x[:, k] - x[:, p])
        for f in range(t):
            values[f] += (list(axes.T @ pos[f] * rig.units) if moves else []) + list(ang[f])
    while _open_depth(lines) >= 0:
        _close(lines, rig, tips)
    lines += ["MOTION", f"Frames: {t}", f"Frame Time: {1 / FPS:.7f}"]
    lines += [" ".join(f"{v:.6f}" for v in row) for row in values]
    path.write_text("\n".join(lines) + "\n")
    return path


def _depth_first(rig: Rig) -> list[int]:
    """Joint indices in the order a BVH hierarchy lists them (each joint's subtree right after it)."""
    names = [n for n, *_ in rig.joints]
    out, stack = [], [0]
    while stack:
        k = stack.pop()
        out.append(k)
        stack += reversed([c for c, (_, p, *_) in enumerate(rig.joints) if p == names[k]])
    return out


def _depth(rig: Rig, k: int) -> int:
    names = [n for n, *_ in rig.joints]
    d, parent = 0, rig.joints[k][1]
    while parent is not None:
        d, parent = d + 1, rig.joints[names.index(parent)][1]
    return d


def _open_depth(lines: list[str]) -> int:
    """Depth of the innermost joint still open in the hierarchy written so far (-1: none)."""
    depth = -1
    for ln in lines[1:]:
        s = ln.strip()
        if s == "{":
            depth += 1
        elif s == "}":
            depth -= 1
    return depth


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 1e-9 else np.array([0.0, 0.0, 1.0])


def _close(lines: list[str], rig: Rig, tips: dict[str, np.ndarray]) -> None:
    """Close the innermost open joint, giving it an End Site if it has no child joint."""
    depth = _open_depth(lines)
    pad = "  " * depth
    last = next(ln for ln in reversed(lines) if ln.strip().startswith(("ROOT", "JOINT", "}")))
    if last.strip().startswith(("ROOT", "JOINT")):  # a leaf
        tip = " ".join(f"{v:.6f}" for v in tips[last.split()[-1]])
        lines += [f"{pad}  End Site", f"{pad}  {{", f"{pad}    OFFSET {tip}", f"{pad}  }}"]
    lines.append(f"{pad}}}")


def _positions(rig: Rig, g: np.ndarray, e: np.ndarray, x_rest: np.ndarray, heads: np.ndarray,
               names: list[str]) -> np.ndarray:
    """(T, J, 3) world joint positions of the rig (ours, metres): anny's root head for the joint standing for
    it, the rest offsets carried by the parents' rotations elsewhere."""
    idx = {n: k for k, (n, *_) in enumerate(rig.joints)}
    x = np.empty((len(g), len(rig.joints), 3))
    for k, (n, parent, bone, _) in enumerate(rig.joints):
        if bone == "root":
            x[:, k] = heads[:, names.index("root")]
        elif parent is None:
            x[:, k] = x_rest[k]
        else:
            p = idx[parent]
            x[:, k] = x[:, p] + np.einsum("tab,b->ta", g[:, p] @ e[p].T, x_rest[k] - x_rest[p])
    return x


# ---------------------------------------------------------------- comparison


def _import(path: Path, body, **kw):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        clip, rep = import_motion(path, body, fps=FPS, ramp_s=0.0, arm_clearance=0.0, **kw)
    return clip, rep, [str(w.message) for w in caught]


def _limb_errors(body, clip, poses: np.ndarray, trans: np.ndarray) -> dict[str, tuple[float, float]]:
    """{limb bone: (largest direction error, largest twist error)} degrees of ``clip`` against the known
    poses, over all frames."""
    rest = anny_rest(body)
    names = body.bone_names
    _, want = posed_bones(body, poses, trans, rest)
    _, got = posed_bones(body, clip.poses, clip.root_translation, rest)
    out = {}
    for bone in LIMB_BONES:
        b = names.index(bone)
        d0 = rest.heads[names.index(_TAIL[bone.split(".")[0]] + "." + bone[-1])] - rest.heads[b]
        d0 /= np.linalg.norm(d0)
        n0 = np.cross(d0, [0.0, 1.0, 0.0] if abs(d0[1]) < 0.9 else [1.0, 0.0, 0.0])
        dw, dg = want[:, b] @ d0, got[:, b] @ d0
        nw, ng = want[:, b] @ n0, got[:, b] @ n0
        ng = ng - np.sum(ng * dw, 1, keepdims=True) * dw  # twist compared about the known bone
        nw = nw - np.sum(nw * dw, 1, keepdims=True) * dw
        cos = lambda a, c: np.sum(a * c, 1) / np.linalg.norm(a, axis=1) / np.linalg.norm(c, axis=1)  # noqa: E731
        out[bone] = (float(np.degrees(np.arccos(np.clip(cos(dw, dg), -1, 1))).max()),
                     float(np.degrees(np.arccos(np.clip(cos(nw, ng), -1, 1))).max()))
    return out


RIGS = {"mixamo": _mixamo, "daz_poser": _daz, "character_creator": _character_creator, "smpl_bvh": _smpl_bvh}


@pytest.mark.parametrize("rig_name", sorted(RIGS))
def test_rig_bvh_imports_to_the_poses_it_was_written_from(body, tmp_path, rig_name):
    """T- and A-pose rests, a zero pose with the limbs pointing up (CC), y- and z-up, metres and centimetres,
    ZXY / ZYX / XYZ channels, buttocks, a pelvis, twist bones and a root above the hip: limbs within 5 deg in
    direction and twist of the known poses, and the report says so."""
    rig = RIGS[rig_name]()
    poses, trans = _known_poses(body)
    path = write_rig_bvh(body, rig, tmp_path / f"{rig_name}.bvh", poses, trans)
    clip, rep, warned = _import(path, body)
    assert rep.map_name == rig.name
    errors = _limb_errors(body, clip, poses, trans)
    bad = {b: e for b, e in errors.items() if max(e) > 5.0}
    assert not bad, (bad, warned)
    assert rep.p95_deg <= 5.0 and rep.twist_p95_deg <= 5.0, rep.format_bones()
    # the knee bends as anny's do: about +x on lowerleg01
    knee = clip.poses[:, body.bone_names.index("lowerleg01.L")]
    assert knee[-1, 0] > 1.2 and np.abs(knee[-1, 1:]).max() < 0.25
    if rig.up == "z":
        assert any("stands along the file's +z" in n for n in rep.notes), rep.notes
    if rig.builtin and rig_name == "character_creator":  # its collars are turned 90 deg in the zero pose
        assert any("keep_rest refused for" in w and "CC_Base_L_Clavicle (89 deg)" in w for w in warned), warned


def test_the_twist_error_sees_a_twisted_knee(body, tmp_path, monkeypatch):
    """Without the twist from the bending planes (the rest offset turning anny's bone the shortest way onto a
    leg that points up), the knees bend sideways, and the report's twist error says so."""
    import skinfree.motion.rest_pose as rest_pose

    poses, trans = _known_poses(body)
    path = write_rig_bvh(body, _character_creator(), tmp_path / "cc.bvh", poses, trans)
    monkeypatch.setattr(rest_pose, "axis_rotation", lambda axis, angle: np.eye(3))
    clip, rep, _ = _import(path, body)
    errors = _limb_errors(body, clip, poses, trans)
    assert max(e[0] for e in errors.values()) < 5.0  # directions alone are right ...
    assert errors["lowerleg01.L"][1] > 45.0  # ... but the knee is twisted
    assert rep.p95_deg < 5.0 and rep.twist_p95_deg > 45.0, rep.format_twist()


def test_rest_frame_keeps_bones_at_rest_right(body, tmp_path):
    """A rig whose zero pose is no rest pose, with frame 0 in its rest pose: ``rest_frame=0`` keeps the
    collars at anny's rest placement (no refusal) and the limbs within 5 deg."""
    poses, trans = _known_poses(body, n=8)
    path = write_rig_bvh(body, _character_creator(), tmp_path / "cc.bvh", poses, trans, rest_first=True)
    clip, rep, warned = _import(path, body, rest_frame=0, start=1 / FPS)
    assert not any("keep_rest refused" in w for w in warned), warned
    assert rep.rest_frame == 0 and "clavicle.L" in rep.rest_offset_deg
    errors = _limb_errors(body, clip, poses, trans)
    assert max(max(e) for e in errors.values()) <= 5.0, errors
    i = body.bone_names.index("clavicle.L")
    want = posed_bones(body, poses, trans, anny_rest(body))[1][:, i]
    got = posed_bones(body, clip.poses, clip.root_translation, anny_rest(body))[1][:, i]
    turn = Rotation.from_matrix(np.swapaxes(want, -1, -2) @ got).magnitude()
    assert np.degrees(turn).max() < 5.0
    with pytest.raises(SkinfreeError, match=r"--rest-frame 9 is outside cc \(frames 0 to 8\)"):
        import_motion(path, body, rest_frame=9)


def test_a_single_frame_flip_is_named(body, tmp_path):
    poses, trans = _known_poses(body, n=12)
    foot = body.bone_names.index("foot.R")
    poses[6, foot] = _rv([1, 0, 0], 160)  # the toes point backwards for one frame
    path = write_rig_bvh(body, _mixamo(), tmp_path / "flip.bvh", poses, trans)
    _, _, warned = _import(path, body)
    flips = [w for w in warned if "flip" in w]
    assert len(flips) == 1 and "'mixamorig:RightFoot'" in flips[0] and "frames 5-6, 6-7" in flips[0], warned


def test_clearance_that_hits_its_limit_warns():
    c = ArmClearance({"L": 0.5, "R": 3.0}, {"L": 0.5, "R": 19.0}, {"L": 40.0, "R": 12.0}, {"L": 30, "R": 10})
    w = clearance_warnings(c, "clip")
    assert len(w) == 1 and "L arm reached its 40 deg limit" in w[0] and "0.5 -> 0.5 mm" in w[0]


# ---------------------------------------------------------------- maps: choice by names, names vs paths


def test_no_builtin_map_fits_says_what_each_lacks(body, tmp_path):
    rig = _smpl_bvh()
    rig.joints = [(n.replace("_", "-"), p and p.replace("_", "-"), b, s) for n, p, b, s in rig.joints]
    poses, trans = _known_poses(body, n=3)
    path = write_rig_bvh(body, rig, tmp_path / "odd.bvh", poses, trans)
    with pytest.raises(SkinfreeError) as e:
        import_motion(path, body)
    msg = str(e.value)
    assert msg.startswith("no built-in joint map fits the joints of") and "--map" in msg and "\n" not in msg
    assert "smpl_bvh lacks L_Hip, L_Knee, R_Hip and 5 more" in msg and "mixamo lacks mixamorig:" in msg


def test_builtin_map_names_are_not_read_as_paths(body, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "smpl").mkdir()
    (tmp_path / "cmu_motionbuilder").write_text("not a map")
    assert load_joint_map("smpl").name == "smpl"
    clip, rep = import_motion("01_01_jumps", body, end=0.6, ramp_s=0.5, arm_clearance=0.0)
    assert rep.map_name == "cmu_motionbuilder"
    (tmp_path / "mine.yaml").write_text(Path(load_joint_map.__code__.co_filename).parent.joinpath(
        "mocap", "maps", "smpl.yaml").read_text())
    assert load_joint_map("./mine.yaml").name == "./mine.yaml"
    with pytest.raises(SkinfreeError, match="Is a directory|cannot read"):
        load_joint_map("./smpl")
    with pytest.raises(SkinfreeError, match="unknown joint map 'smpx'"):
        load_joint_map("smpx")


# ---------------------------------------------------------------- bad input


def _cli_error(capsys, argv) -> str:
    from skinfree.cli import main

    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: "), err
    return err[0]


def test_bad_rigs_and_maps_are_one_error_line(body, tmp_path, capsys):
    poses, trans = _known_poses(body, n=3)
    good = write_rig_bvh(body, _mixamo(), tmp_path / "good.bvh", poses, trans).read_text()
    cyc = tmp_path / "cycle.bvh"
    cyc.write_text(good.replace("JOINT mixamorig:LeftToeBase", "JOINT mixamorig:LeftUpLeg", 1))
    assert "nested inside itself (a joint cycle)" in _cli_error(capsys, ["motion", "info", str(cyc)])
    flat = tmp_path / "flat.bvh"
    lines = good.splitlines()
    k = next(i for i, ln in enumerate(lines) if "JOINT mixamorig:LeftFoot" in ln)
    lines[k + 2] = lines[k + 2].split("OFFSET")[0] + "OFFSET 0 0 0"  # the shin has no length
    flat.write_text("\n".join(lines))
    msg = _cli_error(capsys, ["motion", "import", str(flat), "--out", str(tmp_path / "x.npz")])
    assert "'mixamorig:LeftLeg' to 'mixamorig:LeftFoot'" in msg and "zero length" in msg
    twice = tmp_path / "twice.yaml"
    text = Path(load_joint_map.__code__.co_filename).parent.joinpath("mocap", "maps", "mixamo.yaml").read_text()
    twice.write_text(text.replace("  mixamorig:Head: head\n", "  mixamorig:Head: head\n  mixamorig:Neck: neck02\n"))
    msg = _cli_error(capsys, ["motion", "import", str(tmp_path / "good.bvh"), "--map", str(twice), "--out",
                              str(tmp_path / "x.npz")])
    assert "names 'mixamorig:Neck' twice" in msg
    onebone = tmp_path / "onebone.yaml"
    onebone.write_text(text.replace("  mixamorig:Spine1: spine02\n", "  mixamorig:Spine1: spine01\n"))
    assert "both map to anny bone 'spine01'" in _cli_error(
        capsys, ["motion", "info", str(tmp_path / "good.bvh"), "--map", str(onebone)])
    assert "--rest-frame 7 is outside good (frames 0 to 2)" in _cli_error(
        capsys, ["motion", "info", str(tmp_path / "good.bvh"), "--rest-frame", "7"])
    assert not (tmp_path / "x.npz").exists()
