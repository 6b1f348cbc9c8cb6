"""Retarget a source skeleton's motion (BVH, AMASS) onto the anny body, and measure how well it worked.

Method: every mapped anny bone gets the source joint's *world* rotation (relative to the source rest pose),
times a per-bone rest-offset rotation ``Q`` that turns anny's rest bone direction onto the source's rest
bone direction: ``D_anny(t) = G_src(t) @ Q``. anny's ``local-ref`` parameters are then the chain quotients
``D_parent(t)^T @ D(t)`` (verified on anny: a bone's world rotation delta from rest is the product of the
parameters along its chain, and its head turns about its parent's head). Unmapped anny bones follow their
parent. The root's offset is the identity: the axis conversion already makes both rest frames upright and
facing -y, and its "direction" (pelvis to hip joints) differs between skeletons by design, not by pose.

Everything here works in our axes (z up, metres after scaling, the body faces -y at rest, its left at +x);
the readers (:mod:`skinfree.motion.bvh`, :mod:`skinfree.motion.amass`) convert into them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from skinfree.errors import SkinfreeError
from skinfree.io import read_text
from skinfree.motion.clip import MotionClip

#: anny bones a map must drive; a map/file that cannot drive one of them is refused.
REQUIRED_TARGETS = (
    "root", "upperleg01.L", "upperleg01.R", "lowerleg01.L", "lowerleg01.R",
    "upperarm01.L", "upperarm01.R", "lowerarm01.L", "lowerarm01.R",
)
SPINE_TARGETS = ("spine01", "spine02", "spine03", "spine04", "spine05")
_EPS_LEN = 1e-4  # relative to the leg length: shorter bones have no direction


# --------------------------------------------------------------------------------------------------------
# Source motion


@dataclass
class SourceMotion:
    """A source skeleton's motion, already in our axes (z up, faces -y at rest, its left at +x).

    Attributes:
        name: clip name (file stem).
        joint_names: J names; parents come before children.
        parents: J parent indices, -1 for the root.
        offsets: (J, 3) float64 rest translation of each joint from its parent, source units.
        tips: J optional (3,) rest offsets of the bone tips of leaf joints (BVH ``End Site``), or None.
        local_rotations: (F, J, 3, 3) float64 local rotations; world rotation ``G_j = G_parent @ R_j``, relative
            to the rest pose (at rest every G is the identity).
        local_translations: (F, J, 3) float64 translation of each joint from its parent (the root's: its world
            position), source units; positions follow ``X_j = X_parent + G_parent @ t_j``.
        fps: source frame rate.
        source: what it was read from (file path, format).
        format: ``"bvh"`` or ``"amass"``.
    """

    name: str
    joint_names: list[str]
    parents: list[int]
    offsets: np.ndarray
    tips: list[np.ndarray | None]
    local_rotations: np.ndarray
    local_translations: np.ndarray
    fps: float
    source: str = ""
    format: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.local_rotations.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.num_frames - 1) / self.fps

    def rest_positions(self) -> np.ndarray:
        """(J, 3) rest joint positions relative to the root joint, source units."""
        p = np.zeros((len(self.parents), 3))
        for j, par in enumerate(self.parents):
            p[j] = p[par] + self.offsets[j] if par >= 0 else 0.0
        return p


def forward_kinematics(parents: list[int], rot: np.ndarray, trans: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World rotations (T, J, 3, 3) and positions (T, J, 3) from local rotations (T, J, 3, 3) and
    translations (T, J, 3) (parents before children)."""
    g = np.empty_like(rot)
    x = np.empty(trans.shape)
    for j, p in enumerate(parents):
        if p < 0:
            g[:, j], x[:, j] = rot[:, j], trans[:, j]
        else:
            g[:, j] = g[:, p] @ rot[:, j]
            x[:, j] = x[:, p] + np.einsum("tab,tb->ta", g[:, p], trans[:, j])
    return g, x


# --------------------------------------------------------------------------------------------------------
# Rotation helpers (quaternions are scipy's x, y, z, w)


def _slerp(q0: np.ndarray, q1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Spherical interpolation of unit quaternions q0, q1 (..., 4) by weights w broadcastable to (...)."""
    w = np.asarray(w, dtype=np.float64)[..., None]
    d = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(d < 0, -q1, q1)  # the short way round
    d = np.abs(d).clip(max=1.0)
    theta = np.arccos(d)
    s = np.sin(theta)
    small = s < 1e-6
    a = np.where(small, 1 - w, np.sin((1 - w) * theta) / np.where(small, 1, s))
    b = np.where(small, w, np.sin(w * theta) / np.where(small, 1, s))
    q = a * q0 + b * q1
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def _mats_to_quats(m: np.ndarray) -> np.ndarray:
    return Rotation.from_matrix(m.reshape(-1, 3, 3)).as_quat().reshape(*m.shape[:-2], 4)


def _quats_to_mats(q: np.ndarray) -> np.ndarray:
    return Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(*q.shape[:-1], 3, 3)


def _min_rotation(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction a (3,) onto direction b (3,)."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s, c = np.linalg.norm(v), float(a @ b)
    if s < 1e-9:
        if c > 0:
            return np.eye(3)
        # opposite: half a turn about any axis perpendicular to a
        perp = np.cross(a, [1.0, 0, 0] if abs(a[0]) < 0.9 else [0, 1.0, 0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(v / s * np.arctan2(s, c)).as_matrix()


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def resample(
    src: SourceMotion, fps: float, start: float | None, end: float | None
) -> tuple[np.ndarray, np.ndarray, float, float]:
    """Local rotations (T, J, 3, 3) and translations (T, J, 3) of the window [start, end] seconds at ``fps``
    (slerp between neighbouring source frames, lerp for translations), and the window's (start, end)."""
    if not (np.isfinite(fps) and fps > 0):
        raise SkinfreeError(f"fps must be a positive number, got {fps}")
    dur = src.duration
    s = 0.0 if start is None else float(start)
    e = dur if end is None else float(end)
    if not (np.isfinite(s) and np.isfinite(e)):
        raise SkinfreeError(f"window start/end must be finite seconds, got {start}, {end}")
    tol = 0.5 / src.fps
    if s < 0 or s > dur + tol:
        raise SkinfreeError(f"--start {s:g} s is outside {src.name} (0 to {dur:.2f} s)")
    if e > dur + tol:
        raise SkinfreeError(f"--end {e:g} s is past the end of {src.name} ({dur:.2f} s)")
    e = min(e, dur)
    if e <= s:
        raise SkinfreeError(f"the window {s:g} to {e:g} s of {src.name} is empty")
    # a sample within 1% of a frame of the end still counts (CMU's 0.0333332 s is not quite 1/30)
    n = int(np.floor((e - s) * fps + 0.01)) + 1
    rot, tr = _sample_at(src, s + np.arange(n) / fps)
    return rot, tr, s, e


def _sample_at(src: SourceMotion, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, J, 3, 3) and translations (T, J, 3) at ``times`` seconds (clamped to the clip)."""
    u = np.clip(np.asarray(times, np.float64) * src.fps, 0, src.num_frames - 1)  # fractional source frame
    i0 = np.floor(u).astype(int)
    i1 = np.minimum(i0 + 1, src.num_frames - 1)
    w = u - i0
    q = _mats_to_quats(src.local_rotations)
    rot = _quats_to_mats(_slerp(q[i0], q[i1], np.broadcast_to(w[:, None], q[i0].shape[:2])))
    tr = src.local_translations[i0] * (1 - w)[:, None, None] + src.local_translations[i1] * w[:, None, None]
    return rot, tr


# --------------------------------------------------------------------------------------------------------
# Joint maps


@dataclass
class JointMap:
    """Source joint -> anny bone.

    Attributes:
        name: the map's name (a built-in map's file stem, or the user file's path).
        joints: {source joint: anny bone}.
        ignore: source joints known to drive nothing (no warning is given for them).
        keep_rest: source joints whose anny bone keeps anny's rest orientation at the source's rest pose
            (rest offset = identity) instead of being turned onto the source's rest bone direction: for
            bones where the two skeletons *place* the joints differently (a straight trunk line vs anny's
            S-curved spine, a collar joint at mid-chest, ankle height), so the direction difference is one
            of skeleton, not of pose. The root always keeps its rest orientation.
    """

    name: str
    joints: dict[str, str]
    ignore: list[str] = field(default_factory=list)
    keep_rest: list[str] = field(default_factory=list)


_MAPS_PACKAGE = "skinfree.motion.mocap.maps"


def builtin_map_names() -> list[str]:
    """Names of the built-in joint maps (YAML files in ``skinfree/motion/mocap/maps``)."""
    d = resources.files(_MAPS_PACKAGE)
    return sorted(p.name[: -len(".yaml")] for p in d.iterdir() if p.name.endswith(".yaml"))


def load_joint_map(path_or_name: str | os.PathLike) -> JointMap:
    """A joint map from a YAML file, or a built-in map by name.

    File format: either a plain mapping ``source_joint: anny_bone``, or
    ``{joints: {source_joint: anny_bone, ...}, ignore: [...], keep_rest: [...]}`` (see :class:`JointMap`).
    """
    import yaml

    p = Path(path_or_name)
    if str(path_or_name) in builtin_map_names() and not p.exists():
        text = resources.files(_MAPS_PACKAGE).joinpath(f"{path_or_name}.yaml").read_text()
        name = str(path_or_name)
    else:
        text = read_text(p, "joint map")
        name = str(p)
    try:
        doc = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise SkinfreeError(f"joint map {name} is not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise SkinfreeError(f"joint map {name} must be a mapping of source joint -> anny bone")
    structured = "joints" in doc
    joints = doc["joints"] if structured else doc
    lists = {k: (doc.get(k) or []) if structured else [] for k in ("ignore", "keep_rest")}
    if structured:
        extra = sorted(set(doc) - {"joints", "ignore", "keep_rest"})
        if extra:
            raise SkinfreeError(f"joint map {name}: unknown key {extra[0]!r} (known: joints, ignore, keep_rest)")
    if not isinstance(joints, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in joints.items()):
        raise SkinfreeError(f"joint map {name}: joints must map source joint names to anny bone names (strings)")
    for k, v in lists.items():
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise SkinfreeError(f"joint map {name}: {k} must be a list of source joint names")
    if not joints:
        raise SkinfreeError(f"joint map {name} maps no joints")
    bad = [k for k in lists["keep_rest"] if k not in joints]
    if bad:
        raise SkinfreeError(f"joint map {name}: keep_rest names {bad[0]!r}, which the map does not map")
    return JointMap(name, dict(joints), list(lists["ignore"]), list(lists["keep_rest"]))


def check_joint_map(jm: JointMap, bone_names: list[str]) -> None:
    """One-line error for a map naming an unknown anny bone, two joints on one bone, or no required bone."""
    unknown = [(s, b) for s, b in jm.joints.items() if b not in bone_names]
    if unknown:
        s, b = unknown[0]
        raise SkinfreeError(f"joint map {jm.name}: {s!r} maps to {b!r}, which is not an anny bone")
    seen: dict[str, str] = {}
    for s, b in jm.joints.items():
        if b in seen:
            raise SkinfreeError(f"joint map {jm.name}: {seen[b]!r} and {s!r} both map to anny bone {b!r}")
        seen[b] = s
    missing = [b for b in REQUIRED_TARGETS if b not in seen]
    if not any(b in seen for b in SPINE_TARGETS):
        missing.append("a spine bone (spine01..spine05)")
    if missing:
        raise SkinfreeError(f"joint map {jm.name} maps no source joint to required anny bone(s): {', '.join(missing)}")


def choose_builtin_map(joint_names: list[str], what: str) -> JointMap:
    """The built-in map naming the most of ``joint_names``; refuses when it names none of them.

    A file the chosen map cannot drive (a required joint missing) is refused later, naming the joint.
    """
    names = set(joint_names)
    scored = [(sum(s in names for s in jm.joints), jm) for jm in map(load_joint_map, builtin_map_names())]
    score, best = max(scored, key=lambda sj: sj[0])
    if score == 0:
        raise SkinfreeError(
            f"no built-in joint map fits the joints of {what} (built-in: {', '.join(builtin_map_names())}); "
            f"pass your own with --map MAP.yaml"
        )
    return best


# --------------------------------------------------------------------------------------------------------
# Report


@dataclass
class RetargetReport:
    """How closely anny's posed bones follow the source's.

    Attributes:
        source: what was imported.
        map_name: the joint map used.
        median_deg, p95_deg: median and 95th percentile, over all measured bones and frames, of the angle
            between the source's world bone direction and anny's.
        per_bone: {anny bone: (median_deg, p95_deg)} over frames; the root is measured by its hip axis.
        scale: metres per source unit applied to the root translation (anny leg length / source leg length).
        num_frames: frames of the clip, ramp included.
        ramp_frames: the leading frames that blend in from the rest pose.
        unmapped: source joints in the file that drive nothing.
        warnings: what the user should know (uncovered joints, ...).
        raw_median_deg, raw_p95_deg, raw_per_bone: the same angles taken literally for every bone with a
            source direction, including, for bones kept at rest (``JointMap.keep_rest``), the constant
            difference in how the two skeletons place those joints.
        rest_offset_deg: {anny bone: degrees} that constant rest-direction difference of the bones kept at rest.
        clearance: the :class:`~skinfree.motion.clearance.ArmClearance` of the arm-clearance step, if it ran.

    For bones whose rest offset turns anny's rest bone onto the source's, the angle compares the source's FK
    bone direction with anny's posed one. For bones kept at rest (root, trunk, collars), the source direction
    is anny's rest bone direction carried by the source joint's world rotation. The root is measured by its
    hip axis (right hip joint -> left hip joint).
    """

    source: str
    map_name: str
    median_deg: float
    p95_deg: float
    per_bone: dict[str, tuple[float, float]]
    scale: float = 1.0
    num_frames: int = 0
    ramp_frames: int = 0
    unmapped: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    raw_median_deg: float = float("nan")
    raw_p95_deg: float = float("nan")
    raw_per_bone: dict[str, tuple[float, float]] = field(default_factory=dict)
    rest_offset_deg: dict[str, float] = field(default_factory=dict)
    clearance: object | None = None  # skinfree.motion.clearance.ArmClearance, when arms were cleared

    def format(self) -> str:
        """``retarget error: median X.X deg, p95 Y.Y deg`` (one line)."""
        return f"retarget error: median {self.median_deg:.1f} deg, p95 {self.p95_deg:.1f} deg"

    def format_clearance(self) -> str | None:
        """``arm clearance: L turned up to X deg on N frames (gap A -> B mm), R ...``, or None."""
        c = self.clearance
        if c is None or not c.gap_before_mm:
            return None
        parts = [f"{s} turned up to {c.max_turn_deg[s]:.1f} deg on {c.frames_changed[s]} frames "
                 f"(gap {c.gap_before_mm[s]:.1f} -> {c.gap_after_mm[s]:.1f} mm)" for s in sorted(c.gap_before_mm)]
        return "arm clearance: " + ", ".join(parts)

    def format_bones(self, worst: int | None = None) -> str:
        """Per-bone lines, worst p95 first, with the literal (raw) angle where it differs."""
        rows = sorted(self.per_bone.items(),
                      key=lambda kv: (-kv[1][1], -self.raw_per_bone.get(kv[0], (0.0, 0.0))[1]))[:worst]
        out = []
        for b, (m, p) in rows:
            line = f"  {b:14s} median {m:5.1f} deg, p95 {p:5.1f} deg"
            if b in self.rest_offset_deg and b in self.raw_per_bone:
                rm, rp = self.raw_per_bone[b]
                line += (f"   (kept at rest; raw median {rm:.1f}, p95 {rp:.1f}: "
                         f"placement differs by {self.rest_offset_deg[b]:.1f})")
            out.append(line)
        if np.isfinite(self.raw_median_deg):
            out.append(f"  raw, placement differences included: median {self.raw_median_deg:.1f} deg, "
                       f"p95 {self.raw_p95_deg:.1f} deg")
        return "\n".join(out)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The report as npz arrays (saved beside a clip; :meth:`MotionClip.load` ignores them)."""
        bones = list(self.per_bone)
        return {
            "retarget_deg": np.array([self.median_deg, self.p95_deg]),
            "retarget_bones": np.array(bones, dtype=str),
            "retarget_bone_deg": np.array([self.per_bone[b] for b in bones], dtype=np.float64).reshape(-1, 2),
            "retarget_scale": np.array(self.scale),
            "source": np.array(self.source),
            "source_map": np.array(self.map_name),
            "ramp_frames": np.array(self.ramp_frames),
            "unmapped_joints": np.array(self.unmapped, dtype=str),
            "retarget_raw_deg": np.array([self.raw_median_deg, self.raw_p95_deg]),
            "retarget_raw_bones": np.array(list(self.raw_per_bone), dtype=str),
            "retarget_raw_bone_deg": np.array(list(self.raw_per_bone.values()), dtype=np.float64).reshape(-1, 2),
            "retarget_rest_bones": np.array(list(self.rest_offset_deg), dtype=str),
            "retarget_rest_deg": np.array(list(self.rest_offset_deg.values()), dtype=np.float64),
        }

    @classmethod
    def from_arrays(cls, z: dict[str, np.ndarray], num_frames: int = 0) -> "RetargetReport | None":
        """The report saved by :meth:`to_arrays`, or None if ``z`` has none."""
        if "retarget_deg" not in z:
            return None
        bones = [str(b) for b in z.get("retarget_bones", [])]
        per = {b: (float(m), float(p)) for b, (m, p) in zip(bones, z["retarget_bone_deg"])}
        med, p95 = (float(v) for v in z["retarget_deg"])
        raw = {str(b): (float(m), float(p)) for b, (m, p) in zip(z.get("retarget_raw_bones", []),
                                                                  z.get("retarget_raw_bone_deg", np.zeros((0, 2))))}
        rest = {str(b): float(d) for b, d in zip(z.get("retarget_rest_bones", []), z.get("retarget_rest_deg", []))}
        rmed, rp95 = (float(v) for v in z.get("retarget_raw_deg", [np.nan, np.nan]))
        return cls(str(z.get("source", "")), str(z.get("source_map", "")), med, p95, per,
                   float(z.get("retarget_scale", 1.0)), num_frames, int(z.get("ramp_frames", 0)),
                   [str(s) for s in z.get("unmapped_joints", [])], [], rmed, rp95, raw, rest)


# --------------------------------------------------------------------------------------------------------
# Retargeting


@dataclass
class _AnnyRest:
    names: list[str]
    parents: list[int]
    heads: np.ndarray  # (B, 3) rest bone heads, metres
    axes: np.ndarray  # (B, 3) rest bone y axes (head -> tail direction)
    sole_z: float  # lowest rest vertex (the floor anny stands on)


def _anny_rest(body) -> _AnnyRest:
    import torch

    if not hasattr(body, "bone_parents"):
        raise SkinfreeError(f"retargeting needs the anny body, got {getattr(body, 'name', type(body).__name__)}")
    j = len(body.bone_names)
    out = body.forward(torch.zeros(1, j, 3))
    p = out.bone_transforms[0].double().cpu().numpy()
    return _AnnyRest(list(body.bone_names), list(body.bone_parents), p[:, :3, 3], p[:, :3, 1],
                     float(out.vertices[0, :, 2].min()))


def _mapped_children(parents: list[int], mapped: dict[int, str]) -> dict[int, list[int]]:
    """For each mapped joint (and -1 for none), its nearest mapped descendants."""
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


def _is_ancestor(parents: list[int], a: int, b: int) -> bool:
    """Whether bone a is a proper ancestor of bone b."""
    b = parents[b]
    while b >= 0:
        if b == a:
            return True
        b = parents[b]
    return False


def _first_tip(src: SourceMotion, j: int, rest: np.ndarray, eps: float) -> np.ndarray | None:
    """Rest direction from joint j to its first descendant (first child first) at a non-zero distance, or its
    end site; None if there is none."""
    kids = [k for k, p in enumerate(src.parents) if p == j]
    stack = list(reversed(kids))
    while stack:
        k = stack.pop()
        d = rest[k] - rest[j]
        if np.linalg.norm(d) > eps:
            return d
        stack.extend(reversed([c for c, p in enumerate(src.parents) if p == k]))
    t = src.tips[j]
    if t is not None and np.linalg.norm(t) > eps:
        return np.asarray(t, dtype=np.float64)
    return None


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

    Returns the clip (poses (T, 104, 3) local-ref axis-angle, root translation (T, 3) metres, T = ramp frames +
    window frames) and the measured :class:`RetargetReport`.
    """
    if not (np.isfinite(ramp_s) and ramp_s >= 0):
        raise SkinfreeError(f"ramp must be a non-negative number of seconds, got {ramp_s}")
    anny = _anny_rest(body)
    check_joint_map(joint_map, anny.names)
    bidx = {b: i for i, b in enumerate(anny.names)}
    sidx = {n: i for i, n in enumerate(src.joint_names)}
    what = src.name
    warnings: list[str] = []

    # required targets the file cannot drive
    for s, b in joint_map.joints.items():
        if s not in sidx and b in REQUIRED_TARGETS:
            raise SkinfreeError(
                f"{what} has no joint {s!r}, which the map {joint_map.name} needs for required anny bone {b!r}"
            )
    present = {s: b for s, b in joint_map.joints.items() if s in sidx}
    if not any(b in SPINE_TARGETS for b in present.values()):
        want = [s for s, b in joint_map.joints.items() if b in SPINE_TARGETS]
        raise SkinfreeError(f"{what} has none of the spine joints the map {joint_map.name} needs ({', '.join(want)})")
    absent = [s for s in joint_map.joints if s not in sidx]
    if absent:
        warnings.append(f"{what}: joints of the map {joint_map.name} not in the file (skipped): {', '.join(absent)}")
    unmapped = [n for n in src.joint_names if n not in joint_map.joints]
    uncovered = [n for n in unmapped if n not in joint_map.ignore]
    if uncovered:
        warnings.append(f"{what}: source joints not in the map {joint_map.name} drive nothing: {', '.join(uncovered)}")

    mapped = {sidx[s]: bidx[b] for s, b in present.items()}  # source joint -> anny bone
    kids = _mapped_children(src.parents, mapped)
    for j, b in mapped.items():
        for c in kids[j]:
            if not _is_ancestor(anny.parents, b, mapped[c]):
                raise SkinfreeError(
                    f"joint map {joint_map.name}: {src.joint_names[c]!r} is below {src.joint_names[j]!r} in {what} "
                    f"but anny bone {anny.names[mapped[c]]!r} is not below {anny.names[b]!r}"
                )
    roots = kids[-1]
    root_j = sidx[next(s for s, b in present.items() if b == "root")]
    if roots != [root_j]:
        extra = [src.joint_names[r] for r in roots if r != root_j]
        raise SkinfreeError(f"joint map {joint_map.name}: {', '.join(extra)} are not below the root joint in {what}")

    # --- rest geometry: leg length, scale, standing hip height
    rest = src.rest_positions()
    leg = {}
    for side in "LR":
        up, lo = sidx[_src_of(present, f"upperleg01.{side}")], sidx[_src_of(present, f"lowerleg01.{side}")]
        foot = _src_of(present, f"foot.{side}")
        shin = rest[sidx[foot]] - rest[lo] if foot else _first_tip(src, lo, rest, 0.0)
        if shin is None:
            raise SkinfreeError(f"{what}: joint {src.joint_names[lo]!r} has no child to measure the shin length by")
        a_up, a_lo, a_ft = bidx[f"upperleg01.{side}"], bidx[f"lowerleg01.{side}"], bidx[f"foot.{side}"]
        leg[side] = (
            float(np.linalg.norm(rest[lo] - rest[up]) + np.linalg.norm(shin)),
            float(np.linalg.norm(anny.heads[a_lo] - anny.heads[a_up])
                  + np.linalg.norm(anny.heads[a_ft] - anny.heads[a_lo])),
            float(rest[root_j, 2] - rest[up, 2]),  # the hip joints' drop below the root joint
        )
    src_leg = float(np.mean([v[0] for v in leg.values()]))
    anny_leg = float(np.mean([v[1] for v in leg.values()]))
    if not src_leg > 0:
        raise SkinfreeError(f"{what}: the legs have zero length at rest")
    scale = anny_leg / src_leg
    eps = _EPS_LEN * src_leg
    # standing: legs straight below the hip joints, the ankle as high above the floor as anny's (scaled)
    ankle_clear = float(np.mean([anny.heads[bidx[f"foot.{s}"], 2] for s in "LR"]) - anny.sole_z) / scale
    stand_h = float(np.mean([v[2] for v in leg.values()])) + src_leg + ankle_clear

    # --- rest offsets Q and measured bone pairs
    Q: dict[int, np.ndarray] = {}
    # (label, source joint driving it, src a, src b, anny a, anny b, kept at rest): the bone's direction is a -> b
    pairs: list[tuple[str, int, int, int, int, int, bool]] = []
    keep = {sidx[s] for s in joint_map.keep_rest if s in sidx} | {root_j}
    head_b = bidx["head"]
    a_min = 1e-4 * anny_leg
    for j in [j for j in range(len(src.parents)) if j in mapped]:  # parents first
        b = mapped[j]
        if j == root_j:
            Q[j] = np.eye(3)
            # measured by the hip axis (right hip joint -> left hip joint), rigid in the pelvis of both skeletons
            hr, hl = sidx[_src_of(present, "upperleg01.R")], sidx[_src_of(present, "upperleg01.L")]
            pairs.append(("root", j, hr, hl, bidx["upperleg01.R"], bidx["upperleg01.L"], True))
            continue
        cands = kids[j]
        towards_head = [c for c in cands if mapped[c] == head_b or _is_ancestor(anny.parents, mapped[c], head_b)]
        prim = towards_head or sorted(cands, key=lambda c: -np.linalg.norm(rest[c] - rest[j]))
        s_d = rest[prim[0]] - rest[j] if prim else None
        a_d = anny.heads[mapped[prim[0]]] - anny.heads[b] if prim else None
        if j in keep:
            q = np.eye(3)
            if prim and np.linalg.norm(a_d) > a_min:
                pairs.append((anny.names[b], j, j, prim[0], b, mapped[prim[0]], True))
        elif prim and np.linalg.norm(s_d) > eps and np.linalg.norm(a_d) > a_min:
            q = _min_rotation(a_d, s_d)  # turn anny's rest bone onto the source's rest bone
            pairs.append((anny.names[b], j, j, prim[0], b, mapped[prim[0]], False))
        elif (tip := _first_tip(src, j, rest, eps)) is not None:
            q = _min_rotation(anny.axes[b], tip)  # a leaf (hand): its tip against anny's bone axis
        else:  # no direction at all: keep the rotation relative to the nearest mapped ancestor
            a = src.parents[j]
            while a not in mapped:
                a = src.parents[a]
            q = Q[a]
        Q[j] = q

    # --- resample, FK, world rotations -> anny local-ref parameters
    rot, tr, t0, t1 = resample(src, fps, start, end)
    n_win = rot.shape[0]
    n_ramp = int(round(ramp_s * fps))
    if ramp_s > 0 and (t1 - t0) + 1e-9 < ramp_s:
        raise SkinfreeError(
            f"the window {t0:g} to {t1:g} s of {what} ({t1 - t0:.2f} s) is shorter than the {ramp_s:g} s ramp"
        )
    # the ramp plays the source's own lead-in to the window, faded in from rest, so poses and root velocity
    # run on smoothly into it (blending to the window's first pose arrived at rest, then jumped to a leg
    # swing of 2.6 m/s in one frame, and the cloth tore)
    lead_t = np.clip(t0 + (np.arange(n_ramp) - n_ramp) / fps, 0.0, None)
    lead_rot, lead_tr = _sample_at(src, lead_t)
    rot, tr = np.concatenate([lead_rot, rot]), np.concatenate([lead_tr, tr])
    n_all = n_ramp + n_win
    g, x = forward_kinematics(src.parents, rot, tr)
    # face -y at the window's first frame: the ramp from rest then blends a posture, not a turn of the whole
    # body (a 90 degree spin within the ramp left the cloth behind, inside the body)
    fwd = g[n_ramp, root_j] @ np.array([0.0, -1.0, 0.0])
    if np.hypot(fwd[0], fwd[1]) > 1e-6:
        yaw = np.arctan2(fwd[0], -fwd[1])
        h = Rotation.from_rotvec([0.0, 0.0, -yaw]).as_matrix()
        g = h @ g
        x = x @ h.T
    nb = len(anny.names)
    D = np.empty((n_all, nb, 3, 3))
    for bi, p in enumerate(anny.parents):
        D[:, bi] = D[:, p] if p >= 0 else np.eye(3)
        src_j = next((j for j, bb in mapped.items() if bb == bi), None)
        if src_j is not None:
            D[:, bi] = g[:, src_j] @ Q[src_j]
    local = np.empty_like(D)
    for bi, p in enumerate(anny.parents):
        local[:, bi] = D[:, bi] if p < 0 else np.swapaxes(D[:, p], -1, -2) @ D[:, bi]
    quats = _mats_to_quats(local)

    root_pos = x[:, root_j] * scale
    trans = np.empty((n_all, 3))
    trans[:, :2] = root_pos[:, :2] - root_pos[n_ramp, :2]  # the window starts at the origin
    trans[:, 2] = root_pos[:, 2] - stand_h * scale  # 0 when standing as tall as the rest pose

    # --- ramp in from the rest pose: weight w rises 0 -> 1 with zero slope at both ends
    if n_ramp:
        w = _smoothstep(np.arange(n_ramp) / n_ramp)
        ident = np.zeros_like(quats[0])
        ident[:, 3] = 1.0
        quats[:n_ramp] = _slerp(np.broadcast_to(ident, (n_ramp, nb, 4)), quats[:n_ramp],
                                np.broadcast_to(w[:, None], (n_ramp, nb)))
        # horizontal velocity faded in by w (integrated back from the window's start), height blended by w
        w_mid = _smoothstep((np.arange(n_ramp) + 0.5) / n_ramp)
        step = np.diff(trans[: n_ramp + 1, :2], axis=0) * w_mid[:, None]
        trans[:n_ramp, :2] = -np.cumsum(step[::-1], axis=0)[::-1]
        trans[:n_ramp, 2] *= w
        trans[:, :2] -= trans[0, :2]
        g, x = g[n_ramp:], x[n_ramp:]  # measured on the window only
    poses = Rotation.from_quat(quats.reshape(-1, 4)).as_rotvec().reshape(-1, nb, 3)
    clearance = None
    if arm_clearance > 0:
        from skinfree.motion.clearance import clear_arms  # poses the body: torch only when a clip is made

        poses, clearance = clear_arms(body, poses, trans, arm_clearance)
    if n_ramp:
        poses[0] = 0.0  # exactly the rest pose (not a 1e-17 rotation)
        trans[0] = 0.0
    clip = MotionClip(name or src.name, poses, trans, float(fps), list(anny.names))

    # --- measure: source FK directions vs anny's posed bone heads (window frames only)
    heads = _posed_heads(body, clip.poses[n_ramp:], clip.root_translation[n_ramp:])
    per_bone, raw_bone, rest_off, samples, raw = {}, {}, {}, [], []
    for label, sj, sa, sb, aa, ab, kept in pairs:
        da = _unit(heads[:, ab] - heads[:, aa])
        a_rest = anny.heads[ab] - anny.heads[aa]
        ds_raw = x[:, sb] - x[:, sa]
        has_raw = bool(np.linalg.norm(rest[sb] - rest[sa]) > eps)
        # a bone kept at rest is compared with its rest direction carried by the source's world rotation:
        # the two skeletons' rest directions differ there by joint placement, which is not a pose error
        ds = _unit(np.einsum("tab,b->ta", g[:, sj], a_rest)) if kept else _unit(ds_raw)
        ang = _angle_deg(ds, da)
        per_bone[label] = (float(np.median(ang)), float(np.percentile(ang, 95)))
        samples.append(ang)
        if has_raw:
            ang_raw = _angle_deg(_unit(ds_raw), da)
            raw_bone[label] = (float(np.median(ang_raw)), float(np.percentile(ang_raw, 95)))
            raw.append(ang_raw)
            if kept:
                rest_off[label] = float(_angle_deg(_unit(rest[sb] - rest[sa]), _unit(a_rest)))
    allang, allraw = np.concatenate(samples), np.concatenate(raw)
    report = RetargetReport(
        src.source or src.name, joint_map.name, float(np.median(allang)), float(np.percentile(allang, 95)),
        per_bone, scale, clip.num_frames, n_ramp, unmapped, warnings,
        raw_median_deg=float(np.median(allraw)), raw_p95_deg=float(np.percentile(allraw, 95)),
        raw_per_bone=raw_bone, rest_offset_deg=rest_off, clearance=clearance,
    )
    return clip, report


def _unit(v: np.ndarray) -> np.ndarray:
    return v / (np.linalg.norm(v, axis=-1, keepdims=True) + 1e-12)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle in degrees between unit vectors a, b (..., 3)."""
    return np.degrees(np.arccos(np.clip(np.sum(a * b, -1), -1.0, 1.0)))


def _src_of(present: dict[str, str], bone: str) -> str | None:
    return next((s for s, b in present.items() if b == bone), None)


def _posed_heads(body, poses: np.ndarray, trans: np.ndarray, chunk: int = 128) -> np.ndarray:
    """(T, B, 3) anny bone heads, metres, from its actual forward pass."""
    import torch

    out = []
    for i in range(0, len(poses), chunk):
        o = body.forward(torch.as_tensor(poses[i : i + chunk]), torch.as_tensor(trans[i : i + chunk]))
        out.append(o.bone_transforms[:, :, :3, 3].double().cpu().numpy())
    return np.concatenate(out)
