"""Joint maps (source joint -> anny bone): the built-in ones for the common rigs, user YAML files, their checks,
and the choice of a built-in map by the joint names a file has.

A map argument names a built-in map (``mixamo``, ``smpl``...) unless it looks like a path: it holds a path
separator or ends in ``.yaml`` / ``.yml`` (``./smpl`` or ``smpl.yaml`` is the user's file). A file called
``smpl`` in the working directory therefore never shadows the built-in map.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import yaml

from skinfree.errors import SkinfreeError
from skinfree.io import read_text

#: anny bones a map must drive; a map/file that cannot drive one of them is refused.
REQUIRED_TARGETS = (
    "root", "upperleg01.L", "upperleg01.R", "lowerleg01.L", "lowerleg01.R",
    "upperarm01.L", "upperarm01.R", "lowerarm01.L", "lowerarm01.R",
)
SPINE_TARGETS = ("spine01", "spine02", "spine03", "spine04", "spine05")
_MAPS_PACKAGE = "skinfree.motion.mocap.maps"
_KEYS = ("joints", "ignore", "keep_rest")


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


class _UniqueKeyLoader(yaml.SafeLoader):
    """YAML's safe loader, refusing a key given twice in one mapping (YAML itself keeps the last silently)."""


def _unique_mapping(loader: _UniqueKeyLoader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise SkinfreeError(f"names {key!r} twice (line {key_node.start_mark.line + 1})")
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_UniqueKeyLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _unique_mapping)


def builtin_map_names() -> list[str]:
    """Names of the built-in joint maps (YAML files in ``skinfree/motion/mocap/maps``)."""
    d = resources.files(_MAPS_PACKAGE)
    return sorted(p.name[: -len(".yaml")] for p in d.iterdir() if p.name.endswith(".yaml"))


def looks_like_path(spec: str | os.PathLike) -> bool:
    """Whether a map argument names a file: it holds a path separator or ends in .yaml / .yml."""
    s = os.fspath(spec)
    return "/" in s or "\\" in s or os.sep in s or s.lower().endswith((".yaml", ".yml"))


def _map_text(path_or_name: str | os.PathLike) -> tuple[str, str]:
    """(text, name) of a built-in map by name, or of the user's file."""
    s = os.fspath(path_or_name)
    if not looks_like_path(s) and s in builtin_map_names():
        return resources.files(_MAPS_PACKAGE).joinpath(f"{s}.yaml").read_text(), s
    if not looks_like_path(s) and not Path(s).exists():
        raise SkinfreeError(
            f"unknown joint map {s!r} (built-in: {', '.join(builtin_map_names())}; name a file of your own by "
            f"a path or a .yaml name)"
        )
    return read_text(Path(s), "joint map"), s


def load_joint_map(path_or_name: str | os.PathLike) -> JointMap:
    """A joint map from a YAML file, or a built-in map by name (see the module docstring for which is which).

    File format: either a plain mapping ``source_joint: anny_bone``, or
    ``{joints: {source_joint: anny_bone, ...}, ignore: [...], keep_rest: [...]}`` (see :class:`JointMap`).
    A key given twice, a joint both mapped and ignored, or a name listed twice is refused.
    """
    text, name = _map_text(path_or_name)
    try:
        doc = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 - a SafeLoader subclass
    except SkinfreeError as e:
        raise SkinfreeError(f"joint map {name} {e}") from None
    except yaml.YAMLError as e:
        raise SkinfreeError(f"joint map {name} is not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(doc, dict):
        raise SkinfreeError(f"joint map {name} must be a mapping of source joint -> anny bone")
    structured = "joints" in doc
    joints = doc["joints"] if structured else doc
    lists = {k: (doc.get(k) or []) if structured else [] for k in _KEYS[1:]}
    if structured:
        extra = sorted(set(doc) - set(_KEYS))
        if extra:
            raise SkinfreeError(f"joint map {name}: unknown key {extra[0]!r} (known: joints, ignore, keep_rest)")
    if not isinstance(joints, dict) or not all(isinstance(k, str) and isinstance(v, str) for k, v in joints.items()):
        raise SkinfreeError(f"joint map {name}: joints must map source joint names to anny bone names (strings)")
    for k, v in lists.items():
        if not isinstance(v, list) or not all(isinstance(x, str) for x in v):
            raise SkinfreeError(f"joint map {name}: {k} must be a list of source joint names")
        twice = sorted({x for x in v if v.count(x) > 1})
        if twice:
            raise SkinfreeError(f"joint map {name}: {k} names {twice[0]!r} twice")
    if not joints:
        raise SkinfreeError(f"joint map {name} maps no joints")
    bad = [k for k in lists["keep_rest"] if k not in joints]
    if bad:
        raise SkinfreeError(f"joint map {name}: keep_rest names {bad[0]!r}, which the map does not map")
    both = [k for k in lists["ignore"] if k in joints]
    if both:
        raise SkinfreeError(f"joint map {name}: {both[0]!r} is both mapped and ignored")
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


def lacking_joints(jm: JointMap, joint_names: list[str]) -> list[str]:
    """The source joints ``jm`` needs (for the required anny bones and a spine bone) that ``joint_names`` lacks."""
    names = set(joint_names)
    lack = [s for s, b in jm.joints.items() if b in REQUIRED_TARGETS and s not in names]
    spine = [s for s, b in jm.joints.items() if b in SPINE_TARGETS]
    if spine and not any(s in names for s in spine):
        lack.append(f"a spine joint ({' / '.join(spine)})")
    return lack


def choose_builtin_map(joint_names: list[str], what: str) -> JointMap:
    """The built-in map that fits ``joint_names`` (names every joint it needs) and names the most of them.

    When none fits: a one-line error naming what each built-in map lacks, asking for ``--map``.
    """
    names = set(joint_names)
    fits, lacks = [], []
    for jm in map(load_joint_map, builtin_map_names()):
        lack = lacking_joints(jm, joint_names)
        if lack:
            more = f" and {len(lack) - 3} more" if len(lack) > 3 else ""
            lacks.append(f"{jm.name} lacks {', '.join(lack[:3])}{more}")
        else:
            fits.append((sum(s in names for s in jm.joints), jm))
    if not fits:
        raise SkinfreeError(
            f"no built-in joint map fits the joints of {what} ({'; '.join(lacks)}); "
            f"pass a map of its joints with --map MAP.yaml"
        )
    return max(fits, key=lambda sj: sj[0])[1]
