"""How closely a retargeted clip follows its source: the report (bone directions, twist, arm clearance,
flips), how it is measured, printed and saved beside the clip.

Measured on the window's frames against the source's own forward kinematics (our axes, after the heading
turn): the **retarget error** is the angle between each mapped limb's source direction and anny's posed one
(the root by its hip axis); the **twist error** is the angle, at the frames where a knee or elbow bends 20
degrees beyond its straightest, between the source limb's hinge (the axis it bends about, the normal of its
bending plane) and the hinge that anny's thigh, shin, upper arm or forearm carries. Bones kept at anny's rest placement (trunk, collars, feet) differ from the source's by how the
skeletons place those joints, so they only enter the *literal* figure (``raw_*``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from skinfree.motion.limbs import LIMBS, anny_hinge, twist_errors
from skinfree.motion.rest_pose import MappedRig, RestOffsets
from skinfree.motion.rotations import angle_deg, rotation_angle_deg, unit

FLIP_DEG = 90.0  # a joint turning further than this between two frames at 30 fps has flipped
_FLIP_FPS = 30.0


@dataclass
class RetargetReport:
    """How closely anny's posed bones follow the source's.

    Attributes:
        source: what was imported.
        map_name: the joint map used.
        median_deg, p95_deg: median and 95th percentile, over the mapped limbs (and the root's hip axis) and
            frames, of the angle between the source's forward-kinematics bone direction and anny's.
        per_bone: {anny bone: (median_deg, p95_deg)} of that angle over frames.
        scale: metres per source unit applied to the root translation (anny leg length / source leg length).
        num_frames: frames of the clip, ramp included.
        ramp_frames: the leading frames that blend in from the rest pose.
        unmapped: source joints in the file that drive nothing.
        warnings: what the user should know (uncovered joints, flips, refused keep_rest, ...).
        raw_median_deg, raw_p95_deg, raw_per_bone: the same angle for every measured bone including those
            kept at anny's rest placement (``JointMap.keep_rest``), whose constant difference in how the two
            skeletons place those joints it includes.
        rest_offset_deg: {anny bone: degrees} that placement difference of the kept bones at the reference pose.
        clearance: the :class:`~skinfree.motion.clearance.ArmClearance` of the arm-clearance step, if it ran.
        twist_median_deg, twist_p95_deg, twist_per_bone: median / 95th percentile degrees between the source
            limbs' bending planes and anny's knee / elbow hinges (NaN / empty where no limb bends past 20 deg).
        twist_fix_deg: {limb: (upper, lower) degrees} the twist each limb's bones took from its bending plane.
        rest_frame: the source frame taken as the rig's rest pose, or None for its zero pose.
        notes: informative lines (e.g. the file's up axis was turned upright).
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
    twist_median_deg: float = float("nan")
    twist_p95_deg: float = float("nan")
    twist_per_bone: dict[str, tuple[float, float]] = field(default_factory=dict)
    twist_fix_deg: dict[str, tuple[float, float]] = field(default_factory=dict)
    rest_frame: int | None = None
    notes: list[str] = field(default_factory=list)

    def format(self) -> str:
        """``retarget error: median X.X deg, p95 Y.Y deg`` (one line)."""
        return f"retarget error: median {self.median_deg:.1f} deg, p95 {self.p95_deg:.1f} deg"

    def format_twist(self) -> str:
        """``twist error: median X.X deg, p95 Y.Y deg`` (one line), or why it was not measured."""
        if not np.isfinite(self.twist_median_deg):
            return "twist error: not measured (no knee or elbow bends past 20 deg)"
        return f"twist error: median {self.twist_median_deg:.1f} deg, p95 {self.twist_p95_deg:.1f} deg"

    def format_clearance(self) -> str | None:
        """``arm clearance: L turned up to X deg on N frames (gap A -> B mm), R ...``, or None."""
        c = self.clearance
        if c is None or not c.gap_before_mm:
            return None
        parts = [f"{s} turned up to {c.max_turn_deg[s]:.1f} deg on {c.frames_changed[s]} frames "
                 f"(gap {c.gap_before_mm[s]:.1f} -> {c.gap_after_mm[s]:.1f} mm)" for s in sorted(c.gap_before_mm)]
        return "arm clearance: " + ", ".join(parts)

    def lines(self) -> list[str]:
        """The report's summary lines: notes, arm clearance, retarget error, twist error."""
        out = [f"note: {n}" for n in self.notes]
        if (line := self.format_clearance()) is not None:
            out.append(line)
        return out + [self.format(), self.format_twist()]

    def format_bones(self, worst: int | None = None) -> str:
        """Per-bone lines, worst p95 first: the limbs' direction and twist errors, then the kept bones'
        literal angles with their placement difference."""
        rows = sorted(self.per_bone.items(), key=lambda kv: -kv[1][1])[:worst]
        out = []
        for b, (m, p) in rows:
            line = f"  {b:14s} median {m:5.1f} deg, p95 {p:5.1f} deg"
            if b in self.twist_per_bone:
                tm, tp = self.twist_per_bone[b]
                line += f"   twist median {tm:.1f}, p95 {tp:.1f}"
            out.append(line)
        for b, d in self.rest_offset_deg.items():
            if b in self.raw_per_bone and b not in self.per_bone:
                rm, rp = self.raw_per_bone[b]
                out.append(f"  {b:14s} kept at rest; literal median {rm:.1f}, p95 {rp:.1f} deg "
                           f"(placement differs by {d:.1f})")
        for limb, (u, lo) in self.twist_fix_deg.items():
            out.append(f"  {limb} twist from its bending plane: {u:+.1f} / {lo:+.1f} deg")
        if np.isfinite(self.raw_median_deg):
            out.append(f"  literal, placement differences included: median {self.raw_median_deg:.1f} deg, "
                       f"p95 {self.raw_p95_deg:.1f} deg")
        return "\n".join(out)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The report as npz arrays (saved beside a clip; :meth:`MotionClip.load` ignores them)."""
        return {
            "retarget_deg": np.array([self.median_deg, self.p95_deg]),
            **_table("retarget_bone", self.per_bone, "retarget_bones"),
            "retarget_scale": np.array(self.scale),
            "source": np.array(self.source),
            "source_map": np.array(self.map_name),
            "ramp_frames": np.array(self.ramp_frames),
            "unmapped_joints": np.array(self.unmapped, dtype=str),
            "retarget_raw_deg": np.array([self.raw_median_deg, self.raw_p95_deg]),
            **_table("retarget_raw_bone", self.raw_per_bone, "retarget_raw_bones"),
            "retarget_rest_bones": np.array(list(self.rest_offset_deg), dtype=str),
            "retarget_rest_deg": np.array(list(self.rest_offset_deg.values()), dtype=np.float64),
            "retarget_twist_deg": np.array([self.twist_median_deg, self.twist_p95_deg]),
            **_table("retarget_twist_bone", self.twist_per_bone, "retarget_twist_bones"),
            **_table("retarget_twist_fix", self.twist_fix_deg, "retarget_twist_limbs"),
            "retarget_rest_frame": np.array(-1 if self.rest_frame is None else self.rest_frame),
            "retarget_notes": np.array(self.notes, dtype=str),
            "retarget_warnings": np.array(self.warnings, dtype=str),
        }

    @classmethod
    def from_arrays(cls, z: dict[str, np.ndarray], num_frames: int = 0) -> "RetargetReport | None":
        """The report saved by :meth:`to_arrays`, or None if ``z`` has none (older files lack the twist)."""
        if "retarget_deg" not in z:
            return None
        med, p95 = (float(v) for v in z["retarget_deg"])
        rmed, rp95 = (float(v) for v in z.get("retarget_raw_deg", [np.nan, np.nan]))
        tmed, tp95 = (float(v) for v in z.get("retarget_twist_deg", [np.nan, np.nan]))
        rest = {str(b): float(d) for b, d in zip(z.get("retarget_rest_bones", []), z.get("retarget_rest_deg", []))}
        frame = int(z.get("retarget_rest_frame", -1))
        return cls(
            str(z.get("source", "")), str(z.get("source_map", "")), med, p95,
            _untable(z, "retarget_bone", "retarget_bones"), float(z.get("retarget_scale", 1.0)), num_frames,
            int(z.get("ramp_frames", 0)), [str(s) for s in z.get("unmapped_joints", [])],
            [str(s) for s in z.get("retarget_warnings", [])], rmed, rp95,
            _untable(z, "retarget_raw_bone", "retarget_raw_bones"), rest, None, tmed, tp95,
            _untable(z, "retarget_twist_bone", "retarget_twist_bones"),
            _untable(z, "retarget_twist_fix", "retarget_twist_limbs"), None if frame < 0 else frame,
            [str(s) for s in z.get("retarget_notes", [])],
        )


def _table(key: str, d: dict[str, tuple[float, float]], names_key: str) -> dict[str, np.ndarray]:
    """{name: (a, b)} as a names array and an (N, 2) values array, keys ``names_key`` and ``key + "_deg"``."""
    return {names_key: np.array(list(d), dtype=str),
            key + "_deg": np.array(list(d.values()), dtype=np.float64).reshape(-1, 2)}


def _untable(z: dict[str, np.ndarray], key: str, names_key: str) -> dict[str, tuple[float, float]]:
    values = z.get(key + "_deg", np.zeros((0, 2)))
    return {str(b): (float(m), float(p)) for b, (m, p) in zip(z.get(names_key, []), values)}


def _stats(a: np.ndarray) -> tuple[float, float]:
    return float(np.median(a)), float(np.percentile(a, 95))


def measure_directions(rig: MappedRig, rest: RestOffsets, x: np.ndarray,
                       heads: np.ndarray) -> tuple[dict, dict, list[np.ndarray], list[np.ndarray]]:
    """Per-bone direction errors: (limbs {bone: (median, p95)}, literal {bone: (median, p95)}, the limbs'
    per-frame degrees, everything's per-frame degrees), from the source positions ``x`` (T, J, 3) and anny's
    posed bone heads ``heads`` (T, B, 3) of the window's frames."""
    per, raw, samples, raw_samples = {}, {}, [], []
    for bone in rest.bones:
        ang = angle_deg(unit(x[:, bone.b] - x[:, bone.a]), unit(heads[:, bone.anny_b] - heads[:, bone.anny_a]))
        raw[bone.label] = _stats(ang)
        raw_samples.append(ang)
        if not bone.kept or bone.label == "root":
            per[bone.label] = raw[bone.label]
            samples.append(ang)
    return per, raw, samples, raw_samples


def measure_twist(rig: MappedRig, rest: RestOffsets, g: np.ndarray, heads: np.ndarray,
                  rots: np.ndarray) -> tuple[dict[str, tuple[float, float]], list[np.ndarray]]:
    """Twist errors of the limb bones ({anny bone: (median, p95)}, per-frame degrees) from the source's world
    rotations ``g`` (T, J, 3, 3) and anny's posed heads (T, B, 3) and rotations (T, B, 3, 3), window frames."""
    i = rig.anny.index()
    per, samples = {}, []
    for limb in LIMBS:
        ju, jl = rig.joint_of(limb.upper), rig.joint_of(limb.lower)
        if ju not in rest.limb_tips or jl not in rest.limb_tips:
            continue
        up = np.einsum("tab,b->ta", g[:, ju], rest.limb_tips[ju])
        lo = np.einsum("tab,b->ta", g[:, jl], rest.limb_tips[jl])
        hinge = anny_hinge(limb, rig.anny)
        for bone, tail, which in ((limb.upper, limb.lower, "upper"), (limb.lower, limb.end, "lower")):
            ang = twist_errors(g[:, ju], g[:, jl], up, lo, heads[:, i[tail]] - heads[:, i[bone]],
                               rots[:, i[bone]], hinge, which)
            if len(ang):
                per[bone] = _stats(ang)
                samples.append(ang)
    return per, samples


def flip_warnings(rig: MappedRig, g: np.ndarray, fps: float, first_time: float) -> list[str]:
    """One line per mapped joint that turns more than :data:`FLIP_DEG` between two frames at 30 fps (the
    limit scales with ``fps``), naming the clip frames; ``g`` (T, J, 3, 3) world rotations of the clip's
    frames, the first at ``first_time`` seconds of the source."""
    limit = FLIP_DEG * _FLIP_FPS / fps
    out = []
    for j in sorted(rig.mapped):
        step = rotation_angle_deg(np.swapaxes(g[:-1, j], -1, -2) @ g[1:, j])
        at = np.flatnonzero(step > limit)
        if len(at):
            frames = ", ".join(f"{k}-{k + 1}" for k in at[:4]) + (f" and {len(at) - 4} more" if len(at) > 4 else "")
            out.append(
                f"{rig.what}: joint {rig.src.joint_names[j]!r} (anny {rig.anny.names[rig.mapped[j]]}) turns up to "
                f"{step[at].max():.0f} deg in one frame at clip frames {frames} (source {first_time + at[0] / fps:.2f} s "
                f"on): a flip in the file?")
    return out


def clearance_warnings(clearance, what: str) -> list[str]:
    """A line per arm whose clearance turn reached its limit, or left the gap short of half its aim."""
    out = []
    if clearance is None:
        return out
    for s in sorted(clearance.gap_after_mm):
        after, aim = clearance.gap_after_mm[s], clearance.target_mm
        at_limit = clearance.max_turn_deg[s] >= clearance.limit_deg - 0.5
        if after < 0.5 * aim or (at_limit and after < 0.75 * aim):
            why = f"reached its {clearance.limit_deg:.0f} deg limit" if at_limit else "stopped"
            out.append(f"{what}: the arm clearance turn of the {s} arm {why} with the forearm {after:.1f} mm from "
                       f"the body (gap {clearance.gap_before_mm[s]:.1f} -> {after:.1f} mm, aim {aim:.0f} mm): "
                       f"cloth between them may be crushed")
    return out
