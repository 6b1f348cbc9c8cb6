"""The rig's rest pose and each mapped bone's rest offset onto anny.

Retargeting gives every mapped anny bone the source joint's world rotation times a constant rest offset ``Q``
(:mod:`skinfree.motion.retarget`). ``Q`` is found here from the rig's *reference pose*: its zero pose (every
rotation the identity), or a named frame (``--rest-frame N``) for rigs whose zero pose is not a rest pose.

- **The root** faces where the reference pose's hips face (the hip axis, right -> left, is anny's +x) and
  stands upright; a reference pose whose trunk leans more than 45 degrees from up is aligned by its hips and
  trunk instead, with a warning.
- **Limbs** (and every bone not kept at rest) turn anny's rest bone onto the reference pose's bone direction;
  the thighs, shins, upper arms and forearms then take their **twist from their joint chain**: each is turned
  about its own axis until anny's knee or elbow hinge lies in the plane the source limb bends in over its
  motion (:mod:`skinfree.motion.limbs`), and the hand follows its forearm. So a knee bends forward whatever
  the rig's zero pose, even one with the legs pointing up.
- **Bones kept at rest** (``keep_rest``: trunk, collars, feet, whose joints the skeletons place differently)
  keep anny's rest orientation at the reference pose. That is only right where the reference pose is a rest
  pose for them: a kept bone pointing more than 60 degrees from anny's at the reference pose is refused
  (one warning line names it) and aligned by its direction like a limb.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.motion.limbs import LIMBS, anny_hinge, source_hinge
from skinfree.motion.rotations import angle_deg, axis_rotation, min_rotation, perpendicular, signed_angle, unit, yaw
from skinfree.motion.source import SourceMotion, forward_kinematics, reference_pose
from skinfree.motion.target import AnnyRest

KEEP_LIMIT_DEG = 60.0  # a kept bone further than this from anny's at the reference pose is refused
UPRIGHT_LIMIT_DEG = 45.0  # a reference pose whose trunk leans further than this is not standing
FAR_FROM_REST_DEG = 90.0  # a limb further than this from anny's rest at the reference pose: twist is unknown
_HAND_ALONG_DEG = 45.0  # a hand within this of its forearm's direction follows the forearm's twist
TRUNK_TOP = ("head", "neck03", "neck02", "neck01", "spine01", "spine02", "spine03", "spine04", "spine05")


@dataclass
class MappedRig:
    """A source skeleton with a joint map applied.

    Attributes:
        src: the source motion (our axes, upright).
        anny: anny's rest skeleton.
        mapped: {source joint index: anny bone index}, every mapped joint present in the file.
        kids: {mapped source joint (or -1): its nearest mapped descendants}.
        root: the source joint mapped to anny's root.
        keep: source joints the map keeps at rest (``keep_rest``).
        eps: source lengths below this have no direction (source units).
    """

    src: SourceMotion
    anny: AnnyRest
    mapped: dict[int, int]
    kids: dict[int, list[int]]
    root: int
    keep: set[int]
    eps: float

    def joint_of(self, bone: str) -> int | None:
        """The source joint mapped to anny ``bone``, or None."""
        b = self.anny.index()[bone]
        return next((j for j, bb in self.mapped.items() if bb == b), None)

    @property
    def what(self) -> str:
        return self.src.name


@dataclass
class Bone:
    """A measured bone: anny bone ``label`` driven by source joint ``joint``; its direction runs from source
    joint ``a`` to ``b`` and from anny bone head ``anny_a`` to ``anny_b``; ``kept``: at anny's rest placement."""

    label: str
    joint: int
    a: int
    b: int
    anny_a: int
    anny_b: int
    kept: bool


@dataclass
class RestOffsets:
    """The rest offset of every mapped source joint and what was found on the way.

    Attributes:
        q: {source joint: (3, 3) rest offset}; anny's bone takes ``G_joint(t) @ q``.
        bones: the bones measured by the report.
        kept: source joints at anny's rest placement (the root and the honoured ``keep_rest`` joints).
        limb_tips: {source joint of a limb bone: (3,) its bone vector in its own frame} for the twist report.
        twist_fix_deg: {limb label: degrees} the twist taken from the joint chain (upper bone, lower bone).
        placement_deg: {anny bone: degrees} how far each kept bone points from anny's at the reference pose.
        x_ref, w_ref: (J, 3) joint positions (source units) and (J, 3, 3) world rotations of the reference pose.
        up: (3,) the reference pose's up (world): +z for a standing pose.
        warnings: lines for the user.
    """

    q: dict[int, np.ndarray]
    bones: list[Bone]
    kept: set[int]
    limb_tips: dict[int, np.ndarray] = field(default_factory=dict)
    twist_fix_deg: dict[str, tuple[float, float]] = field(default_factory=dict)
    placement_deg: dict[str, float] = field(default_factory=dict)
    x_ref: np.ndarray | None = None
    w_ref: np.ndarray | None = None
    up: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))
    warnings: list[str] = field(default_factory=list)


def is_ancestor(parents: list[int], a: int, b: int) -> bool:
    """Whether bone a is a proper ancestor of bone b."""
    b = parents[b]
    while b >= 0:
        if b == a:
            return True
        b = parents[b]
    return False


def trunk_top(rig: MappedRig) -> int:
    """The mapped source joint highest up anny's trunk (head, else neck, else the top spine bone)."""
    for bone in TRUNK_TOP:
        j = rig.joint_of(bone)
        if j is not None:
            return j
    raise SkinfreeError(f"{rig.what}: no trunk joint is mapped")  # check_joint_map demands a spine bone


def up_turn(rig: MappedRig, x: np.ndarray) -> np.ndarray:
    """(3, 3) the quarter or half turn that stands the source upright: the axis (+-x, +-y, +-z) nearest the
    median hips -> trunk-top direction over the frames ``x`` (T, J, 3) is turned onto +z (a z-up BVH, read
    as the usual y-up, lies on its back)."""
    hips = [rig.joint_of(f"upperleg01.{s}") for s in "LR"]
    up = np.median(unit(x[:, trunk_top(rig)] - x[:, hips].mean(1)), axis=0)
    k = int(np.argmax(np.abs(up)))
    axis = np.zeros(3)
    axis[k] = np.sign(up[k]) or 1.0
    return min_rotation(axis, np.array([0.0, 0.0, 1.0]))


def _frame(x_axis: np.ndarray, z_hint: np.ndarray) -> np.ndarray:
    """(3, 3) columns x, y, z: x along ``x_axis``, z the part of ``z_hint`` perpendicular to it."""
    x = unit(x_axis)
    z = perpendicular(z_hint, x)
    return np.stack([x, np.cross(z, x), z], axis=1)


def _root_alignment(rig: MappedRig, w: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, list[str]]:
    """(3, 3) anny's root orientation at the reference pose (world), and warnings.

    Standing reference: the turn about +z that puts anny's hip axis (+x) along the source's. Otherwise the
    rotation taking anny's hip axis and trunk onto the source's."""
    hl, hr, top = rig.joint_of("upperleg01.L"), rig.joint_of("upperleg01.R"), trunk_top(rig)
    hip, trunk = x[hl] - x[hr], x[top] - 0.5 * (x[hl] + x[hr])
    lean = float(angle_deg(unit(trunk), np.array([0.0, 0.0, 1.0])))
    tilt = float(np.degrees(np.arcsin(abs(unit(hip)[2]))))
    if lean <= UPRIGHT_LIMIT_DEG and tilt <= UPRIGHT_LIMIT_DEG:
        return yaw(float(np.arctan2(hip[1], hip[0]))), []
    i, heads = rig.anny.index(), rig.anny.heads
    a_trunk = heads[rig.mapped[top]] - 0.5 * (heads[i["upperleg01.L"]] + heads[i["upperleg01.R"]])
    a_hip = heads[i["upperleg01.L"]] - heads[i["upperleg01.R"]]
    return _frame(hip, trunk) @ _frame(a_hip, a_trunk).T, [
        f"{rig.what}: its reference pose does not stand upright (trunk {lean:.0f} deg from up, hips tilted "
        f"{tilt:.0f} deg): its root is aligned by its hips and trunk; --rest-frame N names a frame where the "
        f"rig stands in its rest pose"]


def bone_direction(rig: MappedRig, j: int, w: np.ndarray,
                   x: np.ndarray) -> tuple[int | None, np.ndarray | None, np.ndarray | None]:
    """(source child, its direction at the reference pose (world), anny's rest direction) of mapped joint j;
    the child is None for a leaf measured by its tip; directions None where there is none."""
    an, src, b = rig.anny, rig.src, rig.mapped[j]
    head_b = an.index()["head"]
    cands = rig.kids[j]
    towards_head = [c for c in cands if rig.mapped[c] == head_b or is_ancestor(an.parents, rig.mapped[c], head_b)]
    prim = towards_head or sorted(cands, key=lambda c: -np.linalg.norm(x[c] - x[j]))
    if prim:
        r, a = x[prim[0]] - x[j], an.heads[rig.mapped[prim[0]]] - an.heads[b]
        ok = np.linalg.norm(r) > rig.eps and np.linalg.norm(a) > 1e-4
        if ok or j in rig.keep:
            return prim[0], (r if ok else None), (a if ok else None)
    tip = leaf_tip(src, j, x, w, rig.eps)
    return None, tip, (an.axes[b] if tip is not None else None)


def leaf_tip(src: SourceMotion, j: int, x: np.ndarray, w: np.ndarray, eps: float) -> np.ndarray | None:
    """World direction at the reference pose from joint j to its first descendant (first child first) at a
    non-zero distance, or its end site; None if there is none."""
    stack = list(reversed([k for k, p in enumerate(src.parents) if p == j]))
    while stack:
        k = stack.pop()
        d = x[k] - x[j]
        if np.linalg.norm(d) > eps:
            return d
        stack.extend(reversed([c for c, p in enumerate(src.parents) if p == k]))
    t = src.tips[j]
    if t is not None and np.linalg.norm(t) > eps:
        return w[j] @ np.asarray(t, dtype=np.float64)
    return None


def reference_positions(rig: MappedRig, rest_frame: int | None,
                        up_turn: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (J, 3, 3) and positions (J, 3) of the reference pose: ``rest_frame`` (a source frame),
    or for None the zero pose, stood upright by ``up_turn`` (3, 3) as the source's frames were (:func:`up_turn`)."""
    rot, tr = reference_pose(rig.src, rest_frame)
    if rest_frame is None and up_turn is not None:
        rot[0, rig.src.parents.index(-1)] = up_turn
    g, x = forward_kinematics(rig.src.parents, rot, tr)
    return g[0], x[0]


def rest_offsets(rig: MappedRig, w: np.ndarray, x: np.ndarray, g_all: np.ndarray,
                 rest_frame: int | None) -> RestOffsets:
    """The rest offset of every mapped joint (module docstring), from the reference pose's world rotations
    ``w`` (J, 3, 3) and positions ``x`` (J, 3) (:func:`reference_positions` of ``rest_frame``) and, for the
    limbs' twist, the world rotations ``g_all`` (F, J, 3, 3) of the source's frames."""
    a, warnings = _root_alignment(rig, w, x)
    i = rig.anny.index()
    out = RestOffsets({}, [], {rig.root}, x_ref=x, w_ref=w, up=a[:, 2], warnings=warnings)
    hl, hr = rig.joint_of("upperleg01.L"), rig.joint_of("upperleg01.R")
    out.q[rig.root] = w[rig.root].T @ a
    out.bones.append(Bone("root", rig.root, hr, hl, i["upperleg01.R"], i["upperleg01.L"], True))
    a_hip = rig.anny.heads[i["upperleg01.L"]] - rig.anny.heads[i["upperleg01.R"]]
    out.placement_deg["root"] = float(angle_deg(unit(a @ a_hip), unit(x[hl] - x[hr])))
    refused: list[str] = []
    for j in sorted(rig.mapped):  # parents first
        if j == rig.root:
            continue
        child, r, d = bone_direction(rig, j, w, x)
        label = rig.anny.names[rig.mapped[j]]
        off = float(angle_deg(unit(a @ d), unit(r))) if r is not None else 0.0
        if j in rig.keep and off <= KEEP_LIMIT_DEG:
            out.q[j] = w[j].T @ a
            out.kept.add(j)
            if r is not None:
                out.placement_deg[label] = off
        elif r is not None:
            if j in rig.keep:
                refused.append(f"{rig.src.joint_names[j]} ({off:.0f} deg)")
            out.q[j] = w[j].T @ min_rotation(a @ d, r) @ a
        else:  # no direction at all: keep the rotation relative to the nearest mapped ancestor
            anc = rig.src.parents[j]
            while anc not in rig.mapped:
                anc = rig.src.parents[anc]
            out.q[j] = w[j].T @ w[anc] @ out.q[anc]
        if child is not None and d is not None:
            out.bones.append(Bone(label, j, j, child, rig.mapped[j], rig.mapped[child], j in out.kept))
    if refused:
        at = "its zero pose" if rest_frame is None else f"frame {rest_frame}"
        out.warnings.append(
            f"{rig.what}: keep_rest refused for {', '.join(refused)}: at {at} they point more than "
            f"{KEEP_LIMIT_DEG:.0f} deg from anny's rest bones, so that is no rest pose for them; they are turned "
            f"onto anny's bones by direction instead (--rest-frame N names a frame in rest pose)")
    _limb_twists(rig, out, w, x, a, g_all, rest_frame)
    return out


def _limb_twists(rig: MappedRig, out: RestOffsets, w: np.ndarray, x: np.ndarray, a: np.ndarray,
                 g_all: np.ndarray, rest_frame: int | None) -> None:
    """Turn each limb bone about its own axis so that anny's knee / elbow hinge lies in the source limb's
    bending plane (the hand follows its forearm); a limb that never bends is left as it is, with a warning
    where the reference pose puts it far from anny's rest."""
    for limb in LIMBS:
        ju, jl = rig.joint_of(limb.upper), rig.joint_of(limb.lower)
        r_l = bone_direction(rig, jl, w, x)[1]
        if ju in out.kept or jl in out.kept or r_l is None:
            continue
        r_u = x[jl] - x[ju]
        s_u, s_l = w[ju].T @ r_u, w[jl].T @ r_l
        out.limb_tips[ju], out.limb_tips[jl] = s_u, s_l
        hinge = source_hinge(g_all[:, ju], g_all[:, jl], g_all[:, ju] @ s_u, g_all[:, jl] @ s_l)
        if hinge is None:
            i = rig.anny.index()
            off = float(angle_deg(unit(a @ (rig.anny.heads[i[limb.lower]] - rig.anny.heads[i[limb.upper]])),
                                  unit(r_u)))
            if off > FAR_FROM_REST_DEG:
                at = "its zero pose" if rest_frame is None else f"frame {rest_frame}"
                out.warnings.append(
                    f"{rig.what}: the {limb.label} never bends past 20 deg, so its twist is taken from {at}, which "
                    f"puts it {off:.0f} deg from anny's rest: it may bend sideways (--rest-frame N names a frame "
                    f"in rest pose)")
            continue
        hinge_a = anny_hinge(limb, rig.anny)
        taus = []
        for j, s, n in ((ju, s_u, hinge[0]), (jl, s_l, hinge[1])):
            axis = unit(s)
            tau = signed_angle(out.q[j] @ hinge_a, n, axis)
            out.q[j] = axis_rotation(axis, tau) @ out.q[j]
            taus.append(float(np.degrees(tau)))
        out.twist_fix_deg[limb.label] = (taus[0], taus[1])
        je = rig.joint_of(limb.end)
        # mapped twist bones inside the limb turn with it, and so does a hand that carries on its forearm
        followers = [(j, taus[0]) for j in _between(rig, ju, jl)]
        if je is not None:
            followers += [(j, taus[1]) for j in _between(rig, jl, je)]
            r_e = bone_direction(rig, je, w, x)[1]
            import os
            mode = os.environ.get("HANDMODE", "b")
            if mode == "b" and limb.kind == "elbow" and r_e is not None and angle_deg(unit(r_e), unit(r_l)) <= _HAND_ALONG_DEG:
                followers.append((je, taus[1]))
            if mode == "c" and limb.kind == "elbow" and r_e is not None and je not in out.kept:
                carried = w[jl] @ out.q[jl] @ rig.anny.axes[rig.mapped[je]]
                out.q[je] = w[je].T @ min_rotation(carried, r_e) @ w[jl] @ out.q[jl]
        for j, tau in followers:
            r = bone_direction(rig, j, w, x)[1]
            if j not in out.kept and r is not None:
                out.q[j] = axis_rotation(unit(w[j].T @ r), np.radians(tau)) @ out.q[j]


def _between(rig: MappedRig, a: int, b: int) -> list[int]:
    """The mapped source joints strictly between joint ``a`` and its descendant ``b``."""
    out, j = [], rig.src.parents[b]
    while j >= 0 and j != a:
        if j in rig.mapped:
            out.append(j)
        j = rig.src.parents[j]
    return out
