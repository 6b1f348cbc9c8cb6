"""A BVH (Biovision hierarchy) reader: skeleton, per-joint channel orders, frames and frame time.

Conventions kept from the file: lengths in file units, angles in degrees, the file's own up axis. A joint's
local rotation is the product of its rotation channels in the order they are listed (``Zrotation
Yrotation Xrotation`` -> ``Rz @ Ry @ Rx``), applied after its parent's; position channels, where present,
replace the joint's OFFSET as its translation from the parent (for the root: its position in the world).
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import read_text
from skinfree.motion.source import SourceMotion

_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_NUM = re.compile(r"^[-+]?(\d+\.?\d*|\.\d+)([eE][-+]?\d+)?$")


@dataclass
class BvhJoint:
    """One joint of a BVH skeleton.

    Attributes:
        name: the joint's name in the file.
        parent: index of the parent joint, -1 for the root.
        offset: (3,) translation from the parent at rest, file units.
        channels: the joint's channel names in file order, e.g. ``["Zrotation", "Xrotation", "Yrotation"]``.
        end_site: (3,) offset of the joint's ``End Site`` (the tip of a leaf bone), or None.
    """

    name: str
    parent: int
    offset: np.ndarray
    channels: list[str]
    end_site: np.ndarray | None = None


@dataclass
class BvhMotion:
    """A parsed BVH file.

    Attributes:
        name: the file stem.
        joints: the joints in file order (parents before children).
        frames: (F, C) float64 channel values, C = total channel count, degrees and file units.
        frame_time: seconds between frames.
        source: where it was read from.
    """

    name: str
    joints: list[BvhJoint]
    frames: np.ndarray
    frame_time: float
    source: str = ""
    _offsets: list[int] = field(default_factory=list, repr=False)

    def __post_init__(self) -> None:
        self._offsets = _channel_starts(self.joints)

    @property
    def num_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def joint_names(self) -> list[str]:
        return [j.name for j in self.joints]

    @property
    def parents(self) -> list[int]:
        return [j.parent for j in self.joints]

    def local_rotations(self) -> np.ndarray:
        """(F, J, 3, 3) float64 local rotation matrices from each joint's rotation channels, in channel order."""
        f, nj = self.num_frames, len(self.joints)
        out = np.broadcast_to(np.eye(3), (f, nj, 3, 3)).copy()
        for k, j in enumerate(self.joints):
            s = self._offsets[k]
            for c, ch in enumerate(j.channels):
                if ch.endswith("rotation"):
                    out[:, k] = out[:, k] @ _axis_rotation(ch[0], np.deg2rad(self.frames[:, s + c]))
        return out

    def local_translations(self) -> np.ndarray:
        """(F, J, 3) float64 translation of each joint from its parent: OFFSET, or its position channels."""
        f = self.num_frames
        out = np.stack([np.broadcast_to(j.offset, (f, 3)) for j in self.joints], axis=1).copy()
        for k, j in enumerate(self.joints):
            s = self._offsets[k]
            for c, ch in enumerate(j.channels):
                if ch.endswith("position"):
                    out[:, k, "XYZ".index(ch[0])] = self.frames[:, s + c]
        return out


def _axis_rotation(axis: str, angle: np.ndarray) -> np.ndarray:
    """(F, 3, 3) rotations by ``angle`` (F,) radians about the named axis X, Y or Z."""
    c, s = np.cos(angle), np.sin(angle)
    o, z = np.ones_like(angle), np.zeros_like(angle)
    if axis == "X":
        m = [[o, z, z], [z, c, -s], [z, s, c]]
    elif axis == "Y":
        m = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        m = [[c, -s, z], [s, c, z], [z, z, o]]
    return np.stack([np.stack(r, -1) for r in m], -2)


class _Tokens:
    """Whitespace tokens of the HIERARCHY section, with their line numbers for error messages."""

    def __init__(self, lines: list[str], where: str) -> None:
        self.toks = [(t, i + 1) for i, ln in enumerate(lines) for t in ln.split()]
        self.pos = 0
        self.where = where

    def next(self, what: str) -> tuple[str, int]:
        if self.pos >= len(self.toks):
            raise SkinfreeError(f"{self.where}: hierarchy ends early (expected {what})")
        tok = self.toks[self.pos]
        self.pos += 1
        return tok

    def expect(self, word: str) -> int:
        tok, line = self.next(repr(word))
        if tok != word:
            raise SkinfreeError(f"{self.where}: line {line}: expected {word!r}, found {tok!r}")
        return line

    def number(self, what: str) -> float:
        tok, line = self.next(what)
        if not _NUM.match(tok):
            raise SkinfreeError(f"{self.where}: line {line}: {what} must be a number, found {tok!r}")
        return float(tok)


def _parse_joint(tk: _Tokens, name: str, parent: int, joints: list[BvhJoint]) -> None:
    tk.expect("{")
    tk.expect("OFFSET")
    offset = np.array([tk.number("OFFSET value") for _ in range(3)])
    tk.expect("CHANNELS")
    tok, line = tk.next("channel count")
    if not tok.isdigit():
        raise SkinfreeError(f"{tk.where}: line {line}: channel count must be a whole number, found {tok!r}")
    channels = [tk.next("channel name")[0] for _ in range(int(tok))]
    bad = [c for c in channels if c not in _CHANNELS]
    if bad:
        raise SkinfreeError(f"{tk.where}: line {line}: joint {name!r} has unknown channel {bad[0]!r}")
    if len(set(channels)) != len(channels):
        raise SkinfreeError(f"{tk.where}: line {line}: joint {name!r} lists a channel twice")
    me = len(joints)
    joints.append(BvhJoint(name, parent, offset, channels))
    while True:
        tok, line = tk.next("JOINT, End Site or '}'")
        if tok == "}":
            return
        if tok == "JOINT":
            child, _ = tk.next("joint name")
            if any(j.name == child for j in joints):
                a = me
                while a >= 0 and joints[a].name != child:
                    a = joints[a].parent
                if a >= 0:  # the name of an enclosing joint: a joint cycle
                    raise SkinfreeError(f"{tk.where}: line {line}: joint {child!r} is nested inside itself "
                                        f"(a joint cycle)")
                raise SkinfreeError(f"{tk.where}: line {line}: joint name {child!r} appears twice")
            _parse_joint(tk, child, me, joints)
        elif tok == "End":
            tk.expect("Site")
            tk.expect("{")
            tk.expect("OFFSET")
            joints[me].end_site = np.array([tk.number("End Site OFFSET value") for _ in range(3)])
            tk.expect("}")
        else:
            raise SkinfreeError(f"{tk.where}: line {line}: expected JOINT, End Site or '}}', found {tok!r}")


def parse_bvh_text(text: str, name: str = "bvh", where: str | None = None) -> BvhMotion:
    """Parse BVH ``text``; ``where`` names it in error messages. See :func:`read_bvh`."""
    where = where or name
    lines = text.splitlines()
    try:
        h = next(i for i, ln in enumerate(lines) if ln.strip())
    except StopIteration:
        raise SkinfreeError(f"{where}: the file is empty") from None
    if lines[h].strip() != "HIERARCHY":
        raise SkinfreeError(f"{where}: not a BVH file (no HIERARCHY section at line {h + 1})")
    m = next((i for i, ln in enumerate(lines) if ln.strip() == "MOTION"), None)
    if m is None:
        raise SkinfreeError(f"{where}: no MOTION section (the file is truncated or not BVH)")
    tk = _Tokens(lines[h + 1 : m], where)
    tk.toks = [(t, ln + h + 1) for t, ln in tk.toks]  # line numbers of the whole file
    if not tk.toks:
        raise SkinfreeError(f"{where}: the HIERARCHY section is empty")
    tk.expect("ROOT")
    root, _ = tk.next("root joint name")
    joints: list[BvhJoint] = []
    _parse_joint(tk, root, -1, joints)
    if tk.pos != len(tk.toks):
        tok, line = tk.toks[tk.pos]
        raise SkinfreeError(f"{where}: line {line}: unexpected {tok!r} after the hierarchy (only one ROOT is read)")
    nch = sum(len(j.channels) for j in joints)
    if nch == 0:
        raise SkinfreeError(f"{where}: the skeleton has no channels")

    rest = lines[m + 1 :]
    num_frames, frame_time, i = None, None, 0
    for key in ("Frames:", "Frame Time:"):
        while i < len(rest) and not rest[i].strip():
            i += 1
        if i >= len(rest) or not rest[i].strip().startswith(key):
            raise SkinfreeError(f"{where}: line {m + 2 + i}: expected {key!r} after MOTION (truncated file?)")
        val = rest[i].strip()[len(key) :].strip()
        try:
            if key == "Frames:":
                num_frames = int(val)
            else:
                frame_time = float(val)
        except ValueError:
            raise SkinfreeError(f"{where}: line {m + 2 + i}: bad {key!r} value {val!r}") from None
        i += 1
    assert num_frames is not None and frame_time is not None
    if num_frames < 1:
        raise SkinfreeError(f"{where}: declares {num_frames} frames; a motion needs at least one")
    if not (np.isfinite(frame_time) and frame_time > 0):
        raise SkinfreeError(f"{where}: Frame Time must be a positive number of seconds, got {frame_time}")
    body = [(m + 2 + i + k, ln) for k, ln in enumerate(rest[i:]) if ln.strip()]
    if len(body) < num_frames:
        raise SkinfreeError(
            f"{where}: declares {num_frames} frames but holds {len(body)} frame lines (truncated file?)"
        )
    if len(body) > num_frames:
        raise SkinfreeError(f"{where}: declares {num_frames} frames but holds {len(body)} frame lines")
    frames = np.empty((num_frames, nch))
    for k, (line, ln) in enumerate(body):
        vals = ln.split()
        if len(vals) != nch:
            raise SkinfreeError(
                f"{where}: line {line}: frame {k} has {len(vals)} values, the skeleton has {nch} channels"
                + (" (truncated file?)" if k == num_frames - 1 and len(vals) < nch else "")
            )
        try:
            frames[k] = [float(v) for v in vals]
        except ValueError:
            raise SkinfreeError(f"{where}: line {line}: frame {k} holds a value that is not a number") from None
    bad = ~np.isfinite(frames)
    if bad.any():
        k, c = np.argwhere(bad)[0]
        owner = max(i for i, s in enumerate(_channel_starts(joints)) if s <= c)
        raise SkinfreeError(
            f"{where}: line {body[k][0]}: frame {k} holds a non-finite value ({frames[k, c]}) in channel {c} "
            f"(joint {joints[owner].name!r})"
        )
    return BvhMotion(name, joints, frames, frame_time, source=where)


def _channel_starts(joints: list[BvhJoint]) -> list[int]:
    out, c = [], 0
    for j in joints:
        out.append(c)
        c += len(j.channels)
    return out


def read_bvh(path: str | os.PathLike) -> BvhMotion:
    """Read a BVH file.

    Returns a :class:`BvhMotion` (frames (F, C) in degrees / file units, ``frame_time`` seconds). Raises a
    one-line :class:`SkinfreeError` for a missing, empty, truncated or malformed file, a frame count that
    does not match the frame lines, or a non-finite channel value.
    """
    path = Path(path)
    text = read_text(path, encoding="utf-8", errors="replace")
    return parse_bvh_text(text, name=path.stem, where=str(path))


# BVH world (y up, the subject faces +z, its left at +x) -> ours (z up, faces -y): (x, y, z) -> (x, -z, y)
BVH_TO_WORLD = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])


def bvh_to_source(bvh: BvhMotion):
    """The motion as a :class:`~skinfree.motion.source.SourceMotion` in our axes (z up, faces -y).

    Rotations are conjugated by the axis change (``C R C^T``), offsets and translations rotated (``C t``);
    lengths stay in file units (the retargeting scales by leg length).
    """
    c = BVH_TO_WORLD
    rot = c @ bvh.local_rotations() @ c.T
    tr = bvh.local_translations() @ c.T
    return SourceMotion(
        name=bvh.name,
        joint_names=bvh.joint_names,
        parents=bvh.parents,
        offsets=np.stack([j.offset for j in bvh.joints]) @ c.T,
        tips=[None if j.end_site is None else c @ j.end_site for j in bvh.joints],
        local_rotations=rot,
        local_translations=tr,
        fps=bvh.fps,
        source=bvh.source,
        format="bvh",
    )
