"""Import real motion capture (BVH, AMASS ``.npz``, DeepMimic, or a built-in clip) as an anny :class:`MotionClip`."""

from __future__ import annotations

import os
import warnings
from importlib import resources
from pathlib import Path

import numpy as np

from skinfree.body import get_body
from skinfree.errors import SkinfreeError
from skinfree.io import load_npz
from skinfree.motion.amass import is_amass_npz, read_amass
from skinfree.motion.bvh import bvh_to_source, read_bvh
from skinfree.motion.clip import MotionClip
from skinfree.motion.deepmimic import is_deepmimic_file, read_deepmimic
from skinfree.motion.joint_maps import JointMap, choose_builtin_map, load_joint_map
from skinfree.motion.retarget import retarget
from skinfree.motion.retarget_report import RetargetReport
from skinfree.motion.source import SourceMotion
from skinfree.motion.variants import apply_variant, split_variant

_MOCAP_PACKAGE = "skinfree.motion.mocap"


class MotionImportWarning(UserWarning):
    """Something the user should know about an import that still succeeded (e.g. joints that drive nothing)."""


# built-in clips: folder -> file suffix (names are file stems, unique across folders)
_BUILTIN_DIRS = {"cmu": ".bvh", "deepmimic": ".txt"}


def _builtin_files() -> dict[str, Path]:
    out = {}
    for folder, suffix in _BUILTIN_DIRS.items():
        d = resources.files(_MOCAP_PACKAGE).joinpath(folder)
        for p in d.iterdir():
            if p.name.endswith(suffix):
                out[p.name[: -len(suffix)]] = Path(str(p))
    return out


def builtin_mocap_names() -> list[str]:
    """Names (file stems) of the motion-capture clips shipped with the package: 01_01_jumps, 131_01_walk,
    humanoid3d_walk, ... (``skinfree/motion/mocap/cmu`` and ``deepmimic``; their README.md give the sources)."""
    return sorted(_builtin_files())


def builtin_mocap_path(name: str) -> Path:
    """The file of the built-in clip ``name`` (see :func:`builtin_mocap_names`)."""
    files = _builtin_files()
    if name not in files:
        raise SkinfreeError(f"unknown built-in mocap clip {name!r} (known: {', '.join(sorted(files))})")
    return files[name]


def is_mocap_source(spec: str | os.PathLike) -> bool:
    """Whether ``spec`` names something :func:`import_motion` reads: a .bvh, an AMASS .npz, a DeepMimic
    motion file or a built-in name, optionally with variant suffixes (``~mirror``, ``~speed0.8``)."""
    s = split_variant(spec)[0]
    return (s in builtin_mocap_names() or Path(s).suffix.lower() == ".bvh" or is_amass_npz(s)
            or is_deepmimic_file(s))


def load_source(spec: str | os.PathLike) -> SourceMotion:
    """Read a BVH file, an AMASS ``.npz``, a DeepMimic motion file or a built-in clip name as a
    :class:`SourceMotion` (our axes). A name or path may end in variant suffixes: ``~mirror`` (left/right
    mirror image), ``~speed0.8`` (played at 0.8x speed); see :mod:`skinfree.motion.variants`."""
    s = str(spec)
    base, mirror, speed = split_variant(s)
    if base != s:
        return apply_variant(load_source(base), mirror=mirror, speed=speed)
    if s in builtin_mocap_names():  # a built-in name holds no path separator or suffix: never a file's
        s = str(builtin_mocap_path(s))
    p = Path(s)
    if p.suffix.lower() == ".bvh":
        return bvh_to_source(read_bvh(p))
    if p.suffix.lower() == ".npz":
        if not p.exists():
            raise SkinfreeError(f"{p} does not exist")
        if is_amass_npz(p):
            return read_amass(p)
        raise SkinfreeError(f"{p} is not an AMASS motion (it needs 'poses' (T, 156), 'trans' and 'mocap_framerate')")
    if p.suffix.lower() in (".txt", ".json") and p.exists():
        return read_deepmimic(p)
    if not p.exists():
        raise SkinfreeError(
            f"{s!r} is neither a motion file nor a built-in mocap clip (known: {', '.join(builtin_mocap_names())})"
        )
    raise SkinfreeError(f"{p}: unknown motion format (expected .bvh, an AMASS .npz or a DeepMimic .txt)")


def _body_for(bone_names_or_body):
    if isinstance(bone_names_or_body, (list, tuple)):
        body = get_body("anny")
        if list(bone_names_or_body) != list(body.bone_names):
            raise SkinfreeError("motion import retargets onto anny; the bone names given are not anny's")
        return body
    return bone_names_or_body


def joint_map_for(src: SourceMotion, map_path: str | os.PathLike | None = None) -> JointMap:
    """The user's map if given, else the built-in map for ``src`` (SMPL for AMASS, DeepMimic's for its files,
    by joint names for BVH)."""
    if map_path is not None:
        return load_joint_map(map_path)
    if src.format.startswith("amass"):
        return load_joint_map("smpl")
    if src.format.startswith("deepmimic"):
        return load_joint_map("deepmimic")
    return choose_builtin_map(src.joint_names, src.source or src.name)


def import_motion(
    path: str | os.PathLike,
    bone_names_or_body,
    *,
    map_path: str | os.PathLike | None = None,
    fps: float = 30.0,
    start: float | None = None,
    end: float | None = None,
    ramp_s: float = 0.5,
    arm_clearance: float = 0.02,
    name: str | None = None,
    mirror: bool = False,
    speed: float = 1.0,
    rest_frame: int | None = None,
) -> tuple[MotionClip, RetargetReport]:
    """Import a motion-capture clip retargeted onto anny.

    Args:
        path: a ``.bvh`` file, an AMASS ``.npz``, a DeepMimic ``.txt`` or a built-in clip name
            (:func:`builtin_mocap_names`).
        bone_names_or_body: the anny body, or its bone names (the shared anny body is then used).
        map_path: a YAML joint map (source joint -> anny bone); default: a built-in map picked by joint names.
        fps: output frame rate; the source is resampled (slerp / lerp).
        start, end: window of the source clip in seconds (default: all of it).
        ramp_s: seconds of smooth blend from anny's rest pose prepended before the window (frame 0 is exactly
            the rest pose), so cloth can settle; 0 for none.
        name: clip name (default: the file stem, with any variant suffix).
        mirror, speed: take the clip's left/right mirror image and/or play it ``speed`` times as fast (as the
            ``~mirror`` / ``~speed<f>`` suffixes do); ``start`` and ``end`` count in the variant's time.
        rest_frame: the source frame (0-based) in which the rig stands in its rest pose, for rigs whose zero
            pose is none (see :mod:`skinfree.motion.rest_pose`); None: the zero pose.

    Returns:
        (clip, report): poses (T, 104, 3) axis-angle radians (anny ``local-ref``), root translation (T, 3)
        metres, ``T = round(ramp_s * fps) + floor((end - start) * fps) + 1`` (a sample within 1% of a frame
        of ``end`` counts); and the measured retarget error.
        Warnings (source joints that drive nothing, ...) are issued as :class:`MotionImportWarning` and kept
        in ``report.warnings``.
    """
    body = _body_for(bone_names_or_body)
    if (mirror or speed != 1.0) and split_variant(path)[0] != str(path):
        raise SkinfreeError(f"{path}: give the variant as a suffix or as mirror/speed, not both")
    src = load_source(path)
    if mirror or speed != 1.0:
        src = apply_variant(src, mirror=mirror, speed=speed)
    jm = joint_map_for(src, map_path)
    clip, report = retarget(src, body, jm, fps=fps, start=start, end=end, ramp_s=ramp_s, name=name,
                             arm_clearance=arm_clearance, rest_frame=rest_frame)
    for w in report.warnings:
        warnings.warn(w, MotionImportWarning, stacklevel=2)
    return clip, report


def save_imported(clip: MotionClip, report: RetargetReport, path: str | os.PathLike) -> Path:
    """Write ``clip`` as a :meth:`MotionClip.load`-able ``.npz`` with the report beside it, atomically."""
    path = Path(path)
    if path.suffix.lower() != ".npz":
        raise SkinfreeError(f"a motion clip is written as .npz, got {path.name!r}")
    clip.save(path, **report.to_arrays())
    return path


def load_report(path: str | os.PathLike) -> RetargetReport | None:
    """The retarget report saved in an imported clip ``.npz``, or None for a clip without one."""
    z = load_npz(path)
    n = int(z["poses"].shape[0]) if "poses" in z else 0
    return RetargetReport.from_arrays(z, n)


def resolve_clip(spec: str | os.PathLike, body, **import_kw) -> tuple[MotionClip, RetargetReport | None]:
    """A clip from a motion ``.npz`` (as saved; its report if any), or imported from mocap (``import_kw``)."""
    if is_mocap_source(spec):
        return import_motion(spec, body, **import_kw)
    p = Path(spec)
    if p.suffix.lower() == ".npz" or p.exists():
        clip = MotionClip.load(p)
        clip.check_bones(list(body.bone_names))
        return clip, load_report(p)
    raise SkinfreeError(
        f"{str(spec)!r} is not a motion clip .npz, a .bvh, an AMASS .npz, a DeepMimic .txt or a built-in mocap "
        f"clip ({', '.join(builtin_mocap_names())})"
    )


def _source_info(spec: str | os.PathLike) -> list[str]:
    src = load_source(spec)
    try:
        jm = joint_map_for(src).name
    except SkinfreeError:
        jm = "none fits (pass --map)"
    return [
        f"file: {src.source or spec}",
        f"format: {src.format}",
        f"frames: {src.num_frames}",
        f"fps: {src.fps:g}",
        f"duration: {src.num_frames / src.fps:.2f} s",
        f"joints: {len(src.joint_names)} (built-in map: {jm})",
    ]


def _report_lines(report: RetargetReport) -> list[str]:
    lines = [f"source: {report.source} (map {report.map_name}"
             + (f", rest pose: frame {report.rest_frame})" if report.rest_frame is not None else ")")]
    if np.isfinite(report.raw_median_deg):
        lines.append(f"bone directions taken literally (trunk, collars, feet keep anny's rest placement): "
                     f"median {report.raw_median_deg:.1f} deg, p95 {report.raw_p95_deg:.1f} deg")
    return lines + report.lines()


def motion_info(spec: str | os.PathLike, body=None, **import_kw) -> list[str]:
    """Lines describing a motion: an imported or generated clip ``.npz``, a ``.bvh``, an AMASS ``.npz``, a
    DeepMimic file or a built-in clip name. Imported clips end with their ``retarget error: ...`` and ``twist
    error: ...`` lines and list the warnings of their import (``warning: ...``). A motion-capture source is
    described as read and, given the anny ``body``, retargeted with ``import_kw`` (as :func:`import_motion`)
    and measured the same way; its warnings are issued as :class:`MotionImportWarning`."""
    if is_mocap_source(spec):
        lines = _source_info(spec)
        if body is not None:
            _, report = import_motion(spec, body, **import_kw)
            lines += _report_lines(report)
        return lines
    p = Path(spec)
    clip = MotionClip.load(p)
    z = load_npz(p)
    report = RetargetReport.from_arrays(z, clip.num_frames)
    lines = [
        f"clip: {clip.name}",
        f"frames: {clip.num_frames}" + (f" ({report.ramp_frames} ramp-in from rest)" if report else ""),
        f"fps: {clip.fps:g}",
        f"duration: {clip.num_frames / clip.fps:.2f} s",
        f"bones: {len(clip.bone_names)}",
    ]
    if report is None:
        return lines + ["source: not an imported clip (no retarget report)"]
    return lines + _report_lines(report) + [f"warning: {w}" for w in report.warnings]
