"""Dataclass configurations: YAML files, ``a.b=value`` overrides, JSON round trips.

Every run stores its full configuration (``config_to_dict``) so that it can be rebuilt exactly
(``config_from_dict``). Unknown keys and values of the wrong type are :class:`SkinfreeError`\\ s that
name the offending key, never silently ignored.
"""

from __future__ import annotations

import copy
import dataclasses
import os
import types
import warnings
from pathlib import Path
from typing import Any, Literal, TypeVar, Union, get_args, get_origin, get_type_hints

import yaml

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_write_json, atomic_write_text, read_json

T = TypeVar("T")

def _is_dataclass_type(tp: Any) -> bool:
    return isinstance(tp, type) and dataclasses.is_dataclass(tp)


def _type_name(tp: Any) -> str:
    if get_origin(tp) is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    return getattr(tp, "__name__", None) or str(tp).replace("typing.", "")


def _coerce(value: Any, tp: Any, key: str) -> Any:
    """Check ``value`` against the annotation ``tp`` (converting YAML/JSON forms), or raise."""
    origin = get_origin(tp)
    if tp is Any:
        return value
    if origin in (Union, types.UnionType):
        args = get_args(tp)
        if value is None and type(None) in args:
            return None
        for a in args:
            if a is type(None):
                continue
            try:
                return _coerce(value, a, key)
            except SkinfreeError:
                pass
        raise SkinfreeError(f"config key {key!r}: {value!r} is not a valid {_type_name(tp)}")
    if origin is Literal:
        if value in get_args(tp):
            return value
        raise SkinfreeError(f"config key {key!r}: {value!r} is not {_type_name(tp)}")
    if _is_dataclass_type(tp):
        if isinstance(value, tp):
            return value
        if not isinstance(value, dict):
            raise SkinfreeError(f"config key {key!r} is a section; expected a mapping, got {value!r}")
        return _from_dict(tp, value, prefix=key + ".")
    if origin in (list, tuple):
        if not isinstance(value, (list, tuple)):
            raise SkinfreeError(f"config key {key!r}: expected a list, got {value!r}")
        args = get_args(tp)
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(args) != len(value):
                raise SkinfreeError(f"config key {key!r}: expected {len(args)} items, got {len(value)}")
            return tuple(_coerce(v, a, f"{key}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
        elem = args[0] if args else Any
        out = [_coerce(v, elem, f"{key}[{i}]") for i, v in enumerate(value)]
        return tuple(out) if origin is tuple else out
    if origin is dict:
        if not isinstance(value, dict):
            raise SkinfreeError(f"config key {key!r}: expected a mapping, got {value!r}")
        return dict(value)
    if tp is bool:
        if isinstance(value, bool):
            return value
        raise SkinfreeError(f"config key {key!r}: expected true or false, got {value!r}")
    if tp is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        raise SkinfreeError(f"config key {key!r}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):  # YAML 1.1 reads "1e-4" as a string
            try:
                return float(value)
            except ValueError:
                pass
        raise SkinfreeError(f"config key {key!r}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise SkinfreeError(f"config key {key!r}: expected a string, got {value!r}")
    if isinstance(tp, type) and isinstance(value, tp):
        return value
    raise SkinfreeError(f"config key {key!r}: cannot use {value!r} as {_type_name(tp)}")


def _from_dict(cls: type[T], data: dict, prefix: str = "") -> T:
    hints = get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    for k in data:
        if k not in fields:
            known = ", ".join(sorted(fields))
            raise SkinfreeError(f"unknown config key {prefix + str(k)!r} (known keys here: {known})")
    kwargs = {}
    for name, f in fields.items():
        if name in data:
            kwargs[name] = _coerce(data[name], hints[name], prefix + name)
    obj = cls(**kwargs)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj


def _moved(cls: Any) -> dict[str, str]:
    """``cls.MOVED_KEYS``: old dotted key -> new dotted key of settings that moved (files written before
    still read)."""
    return dict(getattr(cls, "MOVED_KEYS", {}))


def _removed(cls: Any) -> dict[str, tuple[Any, str]]:
    """``cls.REMOVED_KEYS``: dotted key -> (the value it had unless set, the release that removed it)."""
    return dict(getattr(cls, "REMOVED_KEYS", {}))


def _drop_removed(cls: Any, data: dict, where: str) -> None:
    """Take the settings ``cls.REMOVED_KEYS`` names out of ``data``: at their old default they changed nothing
    and are ignored with a warning; any other value asked for something that no longer exists."""
    for key, (default, release) in _removed(cls).items():
        found, value = _pop_key(data, key)
        if not found:
            continue
        if value != default:
            raise SkinfreeError(f"{where}: {key}={value!r} cannot be set, the setting was removed in skinfree "
                                f"{release} (only its default {default!r} is left)")
        warnings.warn(f"{where}: {key} was removed in skinfree {release}; its value {value!r}, the default, "
                      "is ignored", stacklevel=2)


def _pop_key(data: dict, key: str) -> tuple[bool, Any]:
    *path, last = key.split(".")
    for p in path:
        data = data.get(p)
        if not isinstance(data, dict):
            return False, None
    return (True, data.pop(last)) if last in data else (False, None)


def move_keys(cls: Any, data: dict, where: str = "config", *, back: bool = False) -> dict:
    """A copy of nested dict ``data`` with the settings ``cls.MOVED_KEYS`` names under their new keys (``back``:
    under their old keys, the layout earlier runs were recorded in) and, unless ``back``, without the removed
    settings of ``cls.REMOVED_KEYS`` (a warning where they hold their old default).

    Raises:
        SkinfreeError: ``data`` holds a setting under both its old and its new key, or a removed setting at
            another value than its old default.
    """
    data = copy.deepcopy(data)
    if not back:
        _drop_removed(cls, data, where)
    for old, new in _moved(cls).items():
        if back:
            old, new = new, old
        found, value = _pop_key(data, old)
        if not found:
            continue
        *path, last = new.split(".")
        node = data
        for p in path:
            node = node.setdefault(p, {})
            if not isinstance(node, dict):
                raise SkinfreeError(f"{where}: {'.'.join(path)!r} must be a section")
        if last in node:
            raise SkinfreeError(f"{where} gives {old} and {new}, one setting ({old} is its old name): keep {new}")
        node[last] = value
    return data


def config_from_dict(cls: type[T], data: dict) -> T:
    """Build dataclass ``cls`` from a nested dict; missing keys take their defaults; settings that moved
    (``cls.MOVED_KEYS``) are read from their old keys too.

    Raises:
        SkinfreeError: a key that ``cls`` does not have, or a value of the wrong type.
    """
    if not isinstance(data, dict):
        raise SkinfreeError(f"a {cls.__name__} config must be a mapping, got {type(data).__name__}")
    return _from_dict(cls, move_keys(cls, data))


def config_to_dict(cfg: Any) -> dict:
    """Nested plain dict (JSON/YAML-safe: tuples become lists) of a dataclass config."""
    def conv(v: Any) -> Any:
        if dataclasses.is_dataclass(v) and not isinstance(v, type):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, (list, tuple)):
            return [conv(x) for x in v]
        if isinstance(v, dict):
            return {str(k): conv(x) for k, x in v.items()}
        return v
    return conv(cfg)


def _parse_override(text: str) -> tuple[list[str], Any]:
    if "=" not in text:
        raise SkinfreeError(f"override {text!r} must look like key.sub=value")
    key, raw = text.split("=", 1)
    key = key.strip()
    if not key or any(not p for p in key.split(".")):
        raise SkinfreeError(f"override {text!r} has an empty key")
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.split("."), value


def apply_overrides(data: dict, overrides: list[str] | tuple[str, ...], cls: Any = None) -> dict:
    """Set ``a.b=value`` entries (values parsed as YAML) in nested dict ``data`` (modified in place); with
    ``cls``, a key that moved (``cls.MOVED_KEYS``) sets its new key."""
    moved = _moved(cls)
    for text in overrides:
        parts, value = _parse_override(text)
        key = ".".join(parts)
        if key in moved:
            parts = moved[key].split(".")
        node = data
        for p in parts[:-1]:
            nxt = node.get(p)
            if nxt is None:
                nxt = node[p] = {}
            if not isinstance(nxt, dict):
                raise SkinfreeError(f"override {text!r}: {p!r} is not a section")
            node = nxt
        node[parts[-1]] = value
    return data


def load_config(cls: type[T], yaml_path: str | os.PathLike | None = None,
                overrides: list[str] | tuple[str, ...] = ()) -> T:
    """Dataclass ``cls`` from its defaults, then a YAML (or JSON) file, then ``a.b=value`` overrides.

    Args:
        cls: the (nested) config dataclass.
        yaml_path: a ``.yaml``/``.yml``/``.json`` file of nested keys, or None for the defaults.
        overrides: ``"section.key=value"`` strings; values are parsed as YAML (``1e-4``, ``true``, ``[1,2]``).

    Raises:
        SkinfreeError: unreadable file, unknown key (named), or a value of the wrong type.
    """
    data = config_to_dict(cls())
    if yaml_path is not None:
        _merge(data, move_keys(cls, read_yaml_mapping(yaml_path), f"config file {yaml_path}"), cls, "")
    apply_overrides(data, list(overrides), cls)
    return config_from_dict(cls, data)


def read_yaml_mapping(path: str | os.PathLike, what: str = "config file") -> dict:
    """The mapping a YAML (or JSON) file holds (empty file: ``{}``).

    Raises:
        SkinfreeError: the file is missing, not valid YAML, or holds something other than a mapping.
    """
    path = Path(path)
    if not path.is_file():
        raise SkinfreeError(f"{what} {path} does not exist")
    try:
        loaded = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as e:
        raise SkinfreeError(f"{what} {path} is not valid YAML ({str(e).splitlines()[0]})") from None
    if not isinstance(loaded, dict):
        raise SkinfreeError(f"{what} {path} must hold a mapping of keys")
    return loaded


def _merge(dst: dict, src: dict, cls: Any, prefix: str) -> None:
    """Deep-merge ``src`` into ``dst`` (unknown keys are kept so that validation names them)."""
    hints = get_type_hints(cls) if _is_dataclass_type(cls) else {}
    for k, v in src.items():
        sub = hints.get(k)
        if isinstance(v, dict) and isinstance(dst.get(k), dict) and _is_dataclass_type(sub):
            _merge(dst[k], v, sub, prefix + k + ".")
        else:
            dst[k] = v


def save_config(cfg: Any, path: str | os.PathLike) -> None:
    """Write a config atomically: JSON, or YAML where ``path`` ends in ``.yaml``/``.yml``."""
    path = Path(path)
    d = config_to_dict(cfg)
    if path.suffix in (".yaml", ".yml"):
        atomic_write_text(path, yaml.safe_dump(d, sort_keys=False))
    else:
        atomic_write_json(path, d)


def read_config(cls: type[T], path: str | os.PathLike) -> T:
    """Read a config written by :func:`save_config` (JSON or YAML)."""
    path = Path(path)
    if path.suffix in (".yaml", ".yml"):
        return load_config(cls, path)
    return config_from_dict(cls, read_json(path))


__all__ = [
    "apply_overrides",
    "config_from_dict",
    "config_to_dict",
    "load_config",
    "move_keys",
    "read_config",
    "read_yaml_mapping",
    "save_config",
]
