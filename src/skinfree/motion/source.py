"""A source skeleton's motion (what the BVH, AMASS and DeepMimic readers produce): the skeleton, its forward
kinematics, resampling to another frame rate, and the pose retargeting takes as the rig's rest pose.

Everything here is in our axes (z up, the body faces -y at rest, its left at +x), lengths in source units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.motion.rotations import mats_to_quats, quats_to_mats, slerp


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
            to the zero pose (all rotations the identity, where every G is the identity).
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
        """(J, 3) joint positions of the zero pose relative to the root joint, source units."""
        p = np.zeros((len(self.parents), 3))
        for j, par in enumerate(self.parents):
            p[j] = p[par] + self.offsets[j] if par >= 0 else 0.0
        return p


def check_skeleton(joint_names: list[str], parents: list[int], what: str) -> None:
    """One-line error unless ``parents`` is a tree with one root whose parents come before their children.

    A joint cycle (a joint that is its own ancestor) is named as such.
    """
    if len(parents) != len(joint_names) or not parents:
        raise SkinfreeError(f"{what}: {len(joint_names)} joint names but {len(parents)} parents")
    for j, p in enumerate(parents):
        seen, a = {j}, p
        while a >= 0:
            if a >= len(parents) or a in seen:
                bad = joint_names[a] if 0 <= a < len(parents) else str(a)
                raise SkinfreeError(f"{what}: joint {joint_names[j]!r} has a joint cycle in its parents (at {bad!r})")
            seen.add(a)
            a = parents[a]
        if p >= j:
            raise SkinfreeError(f"{what}: joint {joint_names[j]!r} comes before its parent {joint_names[p]!r}")
    roots = [n for n, p in zip(joint_names, parents) if p < 0]
    if len(roots) != 1:
        raise SkinfreeError(f"{what}: a skeleton has one root joint, found {len(roots)} ({', '.join(roots)})")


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


def reference_pose(src: SourceMotion, frame: int | None) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (1, J, 3, 3) and translations (1, J, 3) of the pose taken as the rig's rest pose: the
    zero pose (all rotations the identity, the root at the origin) for ``frame=None``, else that source frame."""
    if frame is None:
        rot = np.broadcast_to(np.eye(3), (1, len(src.parents), 3, 3)).copy()
        tr = np.asarray(src.offsets, np.float64)[None].copy()
        tr[0, 0] = 0.0
        return rot, tr
    if not (isinstance(frame, (int, np.integer)) and 0 <= frame < src.num_frames):
        raise SkinfreeError(
            f"--rest-frame {frame} is outside {src.name} (frames 0 to {src.num_frames - 1})"
        )
    return src.local_rotations[frame : frame + 1].copy(), src.local_translations[frame : frame + 1].copy()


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
    rot, tr = sample_at(src, s + np.arange(n) / fps)
    return rot, tr, s, e


def sample_at(src: SourceMotion, times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Local rotations (T, J, 3, 3) and translations (T, J, 3) at ``times`` seconds (clamped to the clip)."""
    u = np.clip(np.asarray(times, np.float64) * src.fps, 0, src.num_frames - 1)  # fractional source frame
    i0 = np.floor(u).astype(int)
    i1 = np.minimum(i0 + 1, src.num_frames - 1)
    w = u - i0
    q = mats_to_quats(src.local_rotations)
    rot = quats_to_mats(slerp(q[i0], q[i1], np.broadcast_to(w[:, None], q[i0].shape[:2])))
    tr = src.local_translations[i0] * (1 - w)[:, None, None] + src.local_translations[i1] * w[:, None, None]
    return rot, tr
