"""Retarget a source skeleton's motion (BVH, AMASS, DeepMimic) onto the anny body.

Method: every mapped anny bone gets the source joint's *world* rotation times a constant per-bone rest offset
``Q``: ``D_anny(t) = G_src(t) @ Q``, where ``Q`` turns anny's rest bone onto the source bone as it stands in the
rig's rest pose, its twist taken from the knee and elbow bending planes (:mod:`skinfree.motion.rest_pose`).
anny's ``local-ref`` parameters are then the chain quotients ``D_parent(t)^T @ D(t)`` (verified on anny: a
bone's world rotation delta from rest is the product of the parameters along its chain, and its head turns
about its parent's head). Unmapped anny bones follow their parent. A BVH that is not y-up (it lies down when
read as one) is first turned upright.

Everything here works in our axes (z up, metres after scaling, the body faces -y at rest, its left at +x);
the readers (:mod:`skinfree.motion.bvh`, :mod:`skinfree.motion.amass`, :mod:`skinfree.motion.deepmimic`)
convert into them. The pieces: :mod:`~skinfree.motion.source` (the source skeleton, FK, resampling),
:mod:`~skinfree.motion.joint_maps`, :mod:`~skinfree.motion.rest_pose`, :mod:`~skinfree.motion.limbs`,
:mod:`~skinfree.motion.retarget_report`; their public names are importable from here too.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
from scipy.spatial.transform import Rotation

from skinfree.errors import SkinfreeError
from skinfree.motion.bvh import BVH_TO_WORLD
from skinfree.motion.clip import MotionClip
from skinfree.motion.joint_maps import (
    REQUIRED_TARGETS,
    SPINE_TARGETS,
    JointMap,
    builtin_map_names,
    check_joint_map,
    choose_builtin_map,
    load_joint_map,
)
from skinfree.motion.limbs import LIMBS
from skinfree.motion.rest_pose import (
    MappedRig,
    RestOffsets,
    is_ancestor,
    leaf_tip,
    reference_positions,
    rest_offsets,
    up_turn,
)
from skinfree.motion.retarget_report import (
    RetargetReport,
    clearance_warnings,
    flip_warnings,
    measure_directions,
    measure_twist,
)
from skinfree.motion.rotations import mats_to_quats, rotation_angle_deg, slerp, smoothstep, yaw
from skinfree.motion.source import SourceMotion, check_skeleton, forward_kinematics, resample, sample_at
from skinfree.motion.target import AnnyRest, anny_rest, posed_bones

__all__ = [
    "REQUIRED_TARGETS", "SPINE_TARGETS", "JointMap", "RetargetReport", "SourceMotion", "builtin_map_names",
    "check_joint_map", "choose_builtin_map", "forward_kinematics", "load_joint_map", "resample", "retarget",
]

_EPS_LEN = 1e-4  # relative to the leg length: shorter bones have no direction


def _mapped_children(parents: list[int], mapped: dict[int, int]) -> dict[int, list[int]]:
    """For each mapped joint (and -1 for none), its nearest mapped descendants (in the map's order)."""
    near: dict[int, int] = {}
    for j, p in enumerate(parents):
        a = p
        while a >= 0 and a not in mapped:
            a = parents[a]
        near[j] = a
    kids: dict[int, list[int]] = {j: [] for j in list(mapped) + [-1]}
    for j in mapped:
        kids[near[j]].append(j)
    return kids


def map_rig(src: SourceMotion, anny: AnnyRest, jm: JointMap) -> tuple[MappedRig, list[str], list[str]]:
    """``src`` with ``jm`` applied: the :class:`MappedRig` (its ``eps`` still 0), warnings, and the source
    joints that drive nothing. One-line errors for a file the map cannot drive."""
    what = src.name
    check_skeleton(src.joint_names, src.parents, what)
    check_joint_map(jm, anny.names)
    bidx, sidx = anny.index(), {n: i for i, n in enumerate(src.joint_names)}
    for s, b in jm.joints.items():
        if s not in sidx and b in REQUIRED_TARGETS:
            raise SkinfreeError(f"{what} has no joint {s!r}, which the map {jm.name} needs for required anny bone {b!r}")
    present = {s: b for s, b in jm.joints.items() if s in sidx}
    if not any(b in SPINE_TARGETS for b in present.values()):
        want = [s for s, b in jm.joints.items() if b in SPINE_TARGETS]
        raise SkinfreeError(f"{what} has none of the spine joints the map {jm.name} needs ({', '.join(want)})")
    warnings = []
    absent = [s for s in jm.joints if s not in sidx]
    if absent:
        warnings.append(f"{what}: joints of the map {jm.name} not in the file (skipped): {', '.join(absent)}")
    unmapped = [n for n in src.joint_names if n not in jm.joints]
    uncovered = [n for n in unmapped if n not in jm.ignore]
    if uncovered:
        warnings.append(f"{what}: source joints not in the map {jm.name} drive nothing: {', '.join(uncovered)}")
    mapped = {sidx[s]: bidx[b] for s, b in present.items()}
    kids = _mapped_children(src.parents, mapped)
    for j, b in mapped.items():
        for c in kids[j]:
            if not is_ancestor(anny.parents, b, mapped[c]):
                raise SkinfreeError(
                    f"joint map {jm.name}: {src.joint_names[c]!r} is below {src.joint_names[j]!r} in {what} "
                    f"but anny bone {anny.names[mapped[c]]!r} is not below {anny.names[b]!r}"
                )
    root = sidx[next(s for s, b in present.items() if b == "root")]
    if kids[-1] != [root]:
        extra = [src.joint_names[r] for r in kids[-1] if r != root]
        raise SkinfreeError(f"joint map {jm.name}: {', '.join(extra)} are not below the root joint in {what}")
    keep = {sidx[s] for s in jm.keep_rest if s in sidx}
    return MappedRig(src, anny, mapped, kids, root, keep, 0.0), warnings, unmapped


def _stand_upright(rig: MappedRig) -> tuple[MappedRig, np.ndarray, np.ndarray, list[str]]:
    """A BVH rig turned upright if it lies down (:func:`~skinfree.motion.rest_pose.up_turn`): the rig, the turn
    (3, 3), the world rotations (F, J, 3, 3) of all its frames, and a note when it was turned."""
    src = rig.src
    g, x = forward_kinematics(src.parents, src.local_rotations, src.local_translations)
    turn = up_turn(rig, x) if src.format == "bvh" else np.eye(3)
    if np.allclose(turn, np.eye(3)):
        return rig, np.eye(3), g, []
    r = src.parents.index(-1)
    rot, tr = src.local_rotations.copy(), src.local_translations.copy()
    rot[:, r] = turn @ rot[:, r]
    tr[:, r] = tr[:, r] @ turn.T
    up = BVH_TO_WORLD.T @ turn.T @ np.array([0.0, 0.0, 1.0])  # the file's axis that pointed up
    k = int(np.argmax(np.abs(up)))
    note = (f"{src.name} stands along the file's {'+' if up[k] > 0 else '-'}{'xyz'[k]} axis, not +y as BVH "
            f"is read: turned {rotation_angle_deg(turn):.0f} deg upright")
    rig = replace(rig, src=replace(src, local_rotations=rot, local_translations=tr))
    return rig, turn, turn @ g, [note]


def _legs(rig: MappedRig, w: np.ndarray, x: np.ndarray) -> dict[str, tuple[int, int, float]]:
    """Per side (hip joint, knee joint, source leg length) at the reference pose (``w`` (J, 3, 3), ``x``
    (J, 3)). One-line error for a shin with nothing to measure it by."""
    out = {}
    for side in "LR":
        up, lo = rig.joint_of(f"upperleg01.{side}"), rig.joint_of(f"lowerleg01.{side}")
        foot = rig.joint_of(f"foot.{side}")
        shin = x[foot] - x[lo] if foot is not None else leaf_tip(rig.src, lo, x, w, 0.0)
        if shin is None:
            raise SkinfreeError(f"{rig.what}: joint {rig.src.joint_names[lo]!r} has no child to measure the shin length by")
        out[side] = (up, lo, float(np.linalg.norm(x[lo] - x[up]) + np.linalg.norm(shin)))
    if not np.mean([v[2] for v in out.values()]) > 0:
        raise SkinfreeError(f"{rig.what}: the legs have zero length at rest")
    return out


def _leg_geometry(rig: MappedRig, rest: RestOffsets, legs: dict[str, tuple[int, int, float]]) -> tuple[float, float]:
    """(metres per source unit, the standing root height above the source's ankles plus anny's ankle clearance,
    source units): legs straight below the hip joints, ankles as high above the floor as anny's."""
    anny, i = rig.anny, rig.anny.index()
    src_leg = float(np.mean([v[2] for v in legs.values()]))
    anny_leg = float(np.mean([np.linalg.norm(anny.heads[i[f"lowerleg01.{s}"]] - anny.heads[i[f"upperleg01.{s}"]])
                              + np.linalg.norm(anny.heads[i[f"foot.{s}"]] - anny.heads[i[f"lowerleg01.{s}"]])
                              for s in "LR"]))
    scale = anny_leg / src_leg
    drop = float(np.mean([(rest.x_ref[rig.root] - rest.x_ref[up]) @ rest.up for up, _, _ in legs.values()]))
    ankle_clear = float(np.mean([anny.heads[i[f"foot.{s}"], 2] for s in "LR"]) - anny.sole_z) / scale
    return scale, drop + src_leg + ankle_clear


def _check_limb_lengths(rig: MappedRig, x: np.ndarray) -> None:
    """One-line error for a limb bone of zero length at the reference pose ``x`` (J, 3) (no direction)."""
    for limb in LIMBS:
        ju, jl = rig.joint_of(limb.upper), rig.joint_of(limb.lower)
        ends = [(ju, jl, limb.upper)]
        je = rig.joint_of(limb.end)
        if je is not None:
            ends.append((jl, je, limb.lower))
        for a, b, bone in ends:
            if np.linalg.norm(x[b] - x[a]) <= rig.eps:
                n = rig.src.joint_names
                raise SkinfreeError(
                    f"{rig.what}: the bone from {n[a]!r} to {n[b]!r} (anny's {bone}) has zero length at rest, so it "
                    f"has no direction: the skeleton is broken")


def _frames(src: SourceMotion, fps: float, start: float | None, end: float | None,
            ramp_s: float) -> tuple[np.ndarray, np.ndarray, int, float]:
    """Local rotations (T, J, 3, 3) and translations (T, J, 3) of the ramp's lead-in plus the window at
    ``fps``, the number of ramp frames, and the window's start (seconds)."""
    rot, tr, t0, t1 = resample(src, fps, start, end)
    n_ramp = int(round(ramp_s * fps))
    if ramp_s > 0 and (t1 - t0) + 1e-9 < ramp_s:
        raise SkinfreeError(
            f"the window {t0:g} to {t1:g} s of {src.name} ({t1 - t0:.2f} s) is shorter than the {ramp_s:g} s ramp"
        )
    # the ramp plays the source's own lead-in to the window, faded in from rest, so poses and root velocity
    # run on smoothly into it (blending to the window's first pose arrived at rest, then jumped to a leg
    # swing of 2.6 m/s in one frame, and the cloth tore)
    lead_rot, lead_tr = sample_at(src, np.clip(t0 + (np.arange(n_ramp) - n_ramp) / fps, 0.0, None))
    return np.concatenate([lead_rot, rot]), np.concatenate([lead_tr, tr]), n_ramp, t0


def _anny_local(rig: MappedRig, q: dict[int, np.ndarray], g: np.ndarray) -> np.ndarray:
    """anny's local-ref quaternions (T, B, 4) from the source world rotations ``g`` (T, J, 3, 3)."""
    anny = rig.anny
    by_bone = {b: j for j, b in rig.mapped.items()}
    d = np.empty((g.shape[0], len(anny.names), 3, 3))
    for bi, p in enumerate(anny.parents):
        d[:, bi] = d[:, p] if p >= 0 else np.eye(3)
        if bi in by_bone:
            d[:, bi] = g[:, by_bone[bi]] @ q[by_bone[bi]]
    local = np.empty_like(d)
    for bi, p in enumerate(anny.parents):
        local[:, bi] = d[:, bi] if p < 0 else np.swapaxes(d[:, p], -1, -2) @ d[:, bi]
    return mats_to_quats(local)


def _ramp_in(quats: np.ndarray, trans: np.ndarray, n_ramp: int) -> None:
    """Blend the first ``n_ramp`` frames in from the rest pose (in place): pose weight w rising 0 -> 1 with zero
    slope at both ends, horizontal velocity faded in by w (integrated back from the window's start), height
    blended by w."""
    nb = quats.shape[1]
    w = smoothstep(np.arange(n_ramp) / n_ramp)
    ident = np.zeros_like(quats[0])
    ident[:, 3] = 1.0
    quats[:n_ramp] = slerp(np.broadcast_to(ident, (n_ramp, nb, 4)), quats[:n_ramp],
                           np.broadcast_to(w[:, None], (n_ramp, nb)))
    w_mid = smoothstep((np.arange(n_ramp) + 0.5) / n_ramp)
    step = np.diff(trans[: n_ramp + 1, :2], axis=0) * w_mid[:, None]
    trans[:n_ramp, :2] = -np.cumsum(step[::-1], axis=0)[::-1]
    trans[:n_ramp, 2] *= w
    trans[:, :2] -= trans[0, :2]


def _pose_clip(rig: MappedRig, rest: RestOffsets, rot: np.ndarray, tr: np.ndarray, n_ramp: int,
               geometry: tuple[float, float]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """anny poses (T, B, 3) axis-angle and root translation (T, 3) metres from the source's local rotations and
    translations, with the source's world rotations (T, J, 3, 3) and positions (T, J, 3) after the heading turn."""
    scale, stand_h = geometry
    g, x = forward_kinematics(rig.src.parents, rot, tr)
    # face -y at the window's first frame: the ramp from rest then blends a posture, not a turn of the whole
    # body (a 90 degree spin within the ramp left the cloth behind, inside the body)
    fwd = g[n_ramp, rig.root] @ rest.q[rig.root] @ np.array([0.0, -1.0, 0.0])
    if np.hypot(fwd[0], fwd[1]) > 1e-6:
        h = yaw(-float(np.arctan2(fwd[0], -fwd[1])))
        g, x = h @ g, x @ h.T
    quats = _anny_local(rig, rest.q, g)
    root_pos = x[:, rig.root] * scale
    trans = np.empty((len(g), 3))
    trans[:, :2] = root_pos[:, :2] - root_pos[n_ramp, :2]  # the window starts at the origin
    trans[:, 2] = root_pos[:, 2] - stand_h * scale  # 0 when standing as tall as the rest pose
    if n_ramp:
        _ramp_in(quats, trans, n_ramp)
    poses = Rotation.from_quat(quats.reshape(-1, 4)).as_rotvec().reshape(len(g), -1, 3)
    return poses, trans, g, x


def retarget(
    src: SourceMotion,
    body,
    joint_map: JointMap,
    *,
    fps: float = 30.0,
    start: float | None = None,
    end: float | None = None,
    ramp_s: float = 0.5,
    name: str | None = None,
    arm_clearance: float = 0.02,
    rest_frame: int | None = None,
) -> tuple[MotionClip, RetargetReport]:
    """Retarget ``src`` onto anny.

    Args:
        src: the source motion in our axes.
        body: the anny body (its rest skeleton and default shape are used).
        joint_map: source joint -> anny bone.
        fps: output frame rate.
        start, end: window of the source clip in seconds (default: all of it).
        ramp_s: seconds of blend from anny's rest pose prepended before the window (frame 0 is exactly the
            rest pose); 0 for none.
        name: clip name (default: the source's).
        arm_clearance: metres of gap kept between forearms/hands and the trunk by turning the upper arm at
            the shoulder where needed (:mod:`skinfree.motion.clearance`); 0 leaves the arms as retargeted.
        rest_frame: the source frame (0-based) in which the rig stands in its rest pose; None: its zero pose.

    Returns the clip (poses (T, 104, 3) local-ref axis-angle, root translation (T, 3) metres, T = ramp frames +
    window frames) and the measured :class:`RetargetReport`.
    """
    if not (np.isfinite(ramp_s) and ramp_s >= 0):
        raise SkinfreeError(f"ramp must be a non-negative number of seconds, got {ramp_s}")
    anny = anny_rest(body)
    rig, warnings, unmapped = map_rig(src, anny, joint_map)
    rig, turn, g_all, notes = _stand_upright(rig)
    w_ref, x_ref = reference_positions(rig, rest_frame, turn)
    legs = _legs(rig, w_ref, x_ref)
    rig = replace(rig, eps=_EPS_LEN * float(np.mean([v[2] for v in legs.values()])))
    _check_limb_lengths(rig, x_ref)
    rest = rest_offsets(rig, w_ref, x_ref, g_all, rest_frame)
    geometry = _leg_geometry(rig, rest, legs)
    rot, tr, n_ramp, t0 = _frames(rig.src, fps, start, end, ramp_s)
    poses, trans, g, x = _pose_clip(rig, rest, rot, tr, n_ramp, geometry)
    warnings += rest.warnings + flip_warnings(rig, g, fps, t0 - n_ramp / fps)
    clearance = None
    retargeted = poses.copy()  # the error report measures the retargeting, not the clearance's deliberate turn
    if arm_clearance > 0:
        from skinfree.motion.clearance import clear_arms  # poses the body: torch only when a clip is made

        poses, clearance = clear_arms(body, poses, trans, arm_clearance)
        warnings += clearance_warnings(clearance, rig.what)
    if n_ramp:
        poses[0] = 0.0  # exactly the rest pose (not a 1e-17 rotation)
        trans[0] = 0.0
    clip = MotionClip(name or src.name, poses, trans, float(fps), list(anny.names))
    return clip, _report(rig, rest, body, clip, retargeted, n_ramp, g, x, geometry[0], joint_map, unmapped,
                         warnings, clearance, rest_frame, notes)


def _report(rig: MappedRig, rest: RestOffsets, body, clip: MotionClip, retargeted: np.ndarray, n_ramp: int,
            g: np.ndarray, x: np.ndarray, scale: float, jm: JointMap, unmapped: list[str], warnings: list[str],
            clearance, rest_frame: int | None, notes: list[str]) -> RetargetReport:
    """Measure the window's frames (source FK ``g``, ``x`` of the whole clip) against anny's bones posed by
    ``retargeted`` (T, J, 3), the poses before the arm clearance (which the report gives apart)."""
    heads, rots = posed_bones(body, retargeted[n_ramp:], clip.root_translation[n_ramp:], rig.anny)
    per, raw, samples, raw_samples = measure_directions(rig, rest, x[n_ramp:], heads)
    twist, twist_samples = measure_twist(rig, rest, g[n_ramp:], heads, rots)
    allang, allraw = np.concatenate(samples), np.concatenate(raw_samples)
    tw = np.concatenate(twist_samples) if twist_samples else np.zeros(0)
    return RetargetReport(
        rig.src.source or rig.src.name, jm.name, float(np.median(allang)), float(np.percentile(allang, 95)),
        per, scale, clip.num_frames, n_ramp, unmapped, warnings,
        raw_median_deg=float(np.median(allraw)), raw_p95_deg=float(np.percentile(allraw, 95)),
        raw_per_bone=raw, rest_offset_deg=dict(rest.placement_deg), clearance=clearance,
        twist_median_deg=float(np.median(tw)) if len(tw) else float("nan"),
        twist_p95_deg=float(np.percentile(tw, 95)) if len(tw) else float("nan"),
        twist_per_bone=twist, twist_fix_deg=dict(rest.twist_fix_deg), rest_frame=rest_frame, notes=notes,
    )
