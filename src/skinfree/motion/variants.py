"""Variants of a source motion: its left/right mirror image and time-scaled copies.

More real motion without more capture: a mirrored walk leads with the other foot and turns the other way, a
slowed run swings the cloth less. Both act on the :class:`SourceMotion` before retargeting, so the retarget
and its error report see the variant as they would see a captured clip.

Variants are named by suffixes on a clip name, as the presets and ``motion import`` write them:
``humanoid3d_walk~mirror``, ``humanoid3d_run~speed0.8``, ``131_01_walk~mirror~speed1.2`` (order free).
"""

from __future__ import annotations

import os
import re
from dataclasses import replace
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.motion.source import SourceMotion

# our axes put the body's left at +x: the mirror is the reflection x -> -x
_REFLECT = np.diag([-1.0, 1.0, 1.0])
# left/right spellings of joint names in BVH (LeftHip, LHipJoint, lhand), SMPL (left_hip, L_Hip) and DeepMimic
_SIDE_PATTERNS = [("left", "right"), ("Left", "Right"), ("LEFT", "RIGHT")]
_SIDE_PREFIXES = [("L_", "R_"), ("l_", "r_"), ("L", "R"), ("l", "r")]
_SPEED_RANGE = (0.25, 4.0)


def _swapped_names(name: str) -> list[str]:
    out = []
    for a, b in _SIDE_PATTERNS:
        if a in name:
            out.append(name.replace(a, b))
        if b in name:
            out.append(name.replace(b, a))
    for a, b in _SIDE_PREFIXES:
        if name.startswith(a):
            out.append(b + name[len(a):])
        elif name.startswith(b):
            out.append(a + name[len(b):])
    return out


def mirror_partners(joint_names: list[str]) -> list[int]:
    """For each joint, the index of its mirror partner (itself for a joint on the midline).

    A joint's partner is the other side's joint of the same name (``LeftKnee`` / ``RightKnee``, ``lhand`` /
    ``rhand``, ``left_hip`` / ``right_hip``, ``L_Hip`` / ``R_Hip``); a joint with no such name is its own.
    """
    index = {n: i for i, n in enumerate(joint_names)}
    partners = []
    for i, n in enumerate(joint_names):
        match = next((index[c] for c in _swapped_names(n) if c in index and c != n), i)
        partners.append(match)
    for i, j in enumerate(partners):
        if partners[j] != i:
            raise SkinfreeError(
                f"cannot mirror: joints {joint_names[i]!r} and {joint_names[j]!r} do not pair up by name"
            )
    return partners


def mirror_source(src: SourceMotion) -> SourceMotion:
    """The left/right mirror image of ``src``: each joint moves as its partner did, reflected through the
    body's sagittal plane (x -> -x in our axes). Mirroring twice gives ``src`` back.

    Local rotations become ``M R M`` and translations, offsets and tips ``M t`` (``M = diag(-1, 1, 1)``), moved
    to the partner joint; the skeleton must pair up by name so that a partner's parent is the parent's partner.
    """
    p = mirror_partners(src.joint_names)
    for j, par in enumerate(src.parents):
        if (par < 0) != (src.parents[p[j]] < 0) or (par >= 0 and src.parents[p[j]] != p[par]):
            raise SkinfreeError(
                f"cannot mirror {src.name!r}: the skeleton is not symmetric at joint {src.joint_names[j]!r}"
            )
    # new joint k takes old joint p[k]
    rot = _REFLECT @ src.local_rotations[:, p] @ _REFLECT
    trans = src.local_translations[:, p] @ _REFLECT
    offsets = src.offsets[p] @ _REFLECT
    tips = [None if src.tips[k] is None else _REFLECT @ np.asarray(src.tips[k], dtype=np.float64) for k in p]
    return replace(src, local_rotations=rot, local_translations=trans, offsets=offsets, tips=tips)


def _check_speed(factor: float, what: str) -> float:
    lo, hi = _SPEED_RANGE
    if not (np.isfinite(factor) and lo <= factor <= hi):
        raise SkinfreeError(f"{what}: a speed factor lies in [{lo:g}, {hi:g}], got {factor:g}")
    return float(factor)


def speed_source(src: SourceMotion, factor: float) -> SourceMotion:
    """``src`` played ``factor`` times as fast (0.5: half speed, twice as long). Poses are unchanged; the root
    covers the same path in ``1 / factor`` of the time."""
    return replace(src, fps=src.fps * _check_speed(factor, f"motion {src.name!r}"))


def split_variant(spec: str | os.PathLike) -> tuple[str, bool, float]:
    """``(clip, mirror, speed)`` of a clip name or path with variant suffixes (``name~mirror~speed0.8``); only
    the last path component is read for them, and a file that exists as named is a clip as captured."""
    s = str(spec)
    cut = max(s.rfind("/"), s.rfind("\\")) + 1
    name, *mods = s[cut:].split("~")
    if not mods or Path(s).exists():
        return s, False, 1.0
    base = s[:cut] + name
    mirror, speed = False, 1.0
    seen = set()
    for m in mods:
        key = "speed" if m.startswith("speed") else m
        if key in seen:
            raise SkinfreeError(f"motion {spec!r}: the variant {key!r} is given twice")
        seen.add(key)
        if m == "mirror":
            mirror = True
        elif re.fullmatch(r"speed[0-9]*\.?[0-9]+", m):
            speed = _check_speed(float(m[len("speed"):]), f"motion {spec!r}")
        else:
            raise SkinfreeError(f"motion {spec!r}: unknown variant {m!r} (known: ~mirror, ~speed<factor>)")
    if not name:
        raise SkinfreeError(f"motion {spec!r}: no clip before the variant")
    return base, mirror, speed


def variant_suffix(mirror: bool, speed: float) -> str:
    """The suffix :func:`split_variant` reads back (``""`` for the clip as captured)."""
    return ("~mirror" if mirror else "") + (f"~speed{speed:g}" if speed != 1.0 else "")


def apply_variant(src: SourceMotion, mirror: bool = False, speed: float = 1.0) -> SourceMotion:
    """``src`` mirrored and/or time-scaled, renamed with the variant's suffix."""
    if mirror:
        src = mirror_source(src)
    if speed != 1.0:
        src = speed_source(src, speed)
    suffix = variant_suffix(mirror, speed)
    return replace(src, name=src.name + suffix) if suffix else src
