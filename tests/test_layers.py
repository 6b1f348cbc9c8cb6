"""Imports point down the data flow only: a package may import its own modules and those of lower layers.

Every ``import`` / ``from ... import`` of every module under ``src/skinfree`` is read with ``ast``, in-function
and ``TYPE_CHECKING`` imports included, so a loop cannot hide inside a function. Packages of one layer are
independent of each other. To add a package, put it in :data:`LAYERS` (docs/architecture.md shows the same).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# Lowest first. Each entry is a layer; the names in one layer may not import each other.
LAYERS: list[tuple[str, ...]] = [
    ("errors",),
    ("io",),
    ("safe_pickle", "threads", "_warp"),
    ("config",),
    ("geometry",),
    ("body",),
    ("motion", "garments"),
    ("sim",),
    ("data",),
    ("render",),
    ("model",),
    ("train",),
    ("fusion",),
    ("baselines",),
    ("eval",),
    ("viz",),
    ("pipeline",),
    ("cli",),
]
LAYER_OF = {name: i for i, layer in enumerate(LAYERS) for name in layer}
ROOT = "__init__"  # skinfree/__init__.py: the version and the error type only
LAYER_OF[ROOT] = LAYER_OF["errors"] + 0.5


def unit_of(module: str) -> str:
    """The layer unit of a dotted module name: ``skinfree.render.raster`` -> ``render``."""
    parts = module.split(".")
    return ROOT if len(parts) == 1 else parts[1]


def module_name(path: Path, src: Path) -> str:
    parts = list(path.relative_to(src).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def project_imports(path: Path, module: str, src: Path) -> list[tuple[int, str]]:
    """(line, imported skinfree module) of every import statement in ``path``, at any depth."""
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            if target == "skinfree":  # from skinfree import x: x is the unit where it is a module
                out += [(node.lineno, f"skinfree.{a.name}" if _is_module(src, a.name) else "skinfree")
                        for a in node.names]
            else:
                out.append((node.lineno, target))
    return [(line, t) for line, t in out if t == "skinfree" or t.startswith("skinfree.")]


def _is_module(src: Path, name: str) -> bool:
    return (src / "skinfree" / name).is_dir() or (src / "skinfree" / f"{name}.py").is_file()


def upward_imports(src: Path) -> list[str]:
    """One line per import that points up (or sideways between packages of one layer)."""
    bad = []
    for path in sorted((src / "skinfree").rglob("*.py")):
        module = module_name(path, src)
        unit = unit_of(module)
        if unit not in LAYER_OF:
            bad.append(f"{path.relative_to(src)}: package {unit!r} is in no layer")
            continue
        for line, target in project_imports(path, module, src):
            dest = unit_of(target)
            if dest == unit:
                continue
            if dest not in LAYER_OF:
                bad.append(f"{path.relative_to(src)}:{line}: imports {target} (in no layer)")
            elif LAYER_OF[dest] >= LAYER_OF[unit]:
                bad.append(f"{path.relative_to(src)}:{line}: {unit} imports {target} ({dest} is not below {unit})")
    return bad


def test_every_import_points_down_the_data_flow():
    bad = upward_imports(SRC)
    assert not bad, "upward imports:\n" + "\n".join(bad)


def test_the_check_sees_in_function_and_sideways_imports(tmp_path):
    pkg = tmp_path / "skinfree"
    for unit in ("errors", "sim", "fusion", "motion", "garments"):
        (pkg / unit).mkdir(parents=True)
        (pkg / unit / "__init__.py").write_text("")
    (pkg / "__init__.py").write_text("from skinfree.errors import x\n")
    (pkg / "sim" / "a.py").write_text("def f():\n    from skinfree.fusion import sdf\n")
    (pkg / "motion" / "b.py").write_text("from ..garments import c\nfrom . import d\n")
    (pkg / "fusion" / "c.py").write_text("import skinfree.sim.a\nfrom skinfree import errors, __version__\n")
    bad = upward_imports(tmp_path)
    assert len(bad) == 2, bad
    assert "motion/b.py:1: motion imports skinfree.garments" in bad[0]  # sideways, within one layer
    assert "sim/a.py:2: sim imports skinfree.fusion" in bad[1]  # upward, inside a function


@pytest.mark.parametrize("unit", [n for layer in LAYERS for n in layer])
def test_every_layer_names_a_real_package_or_module(unit):
    assert _is_module(SRC, unit)


def test_command_line_parsing_lives_in_cli_only():
    """argparse parsers and sub-commands are built in skinfree/cli/ only (model/weights names
    argparse.Namespace just to unpickle DINO checkpoints safely)."""
    bad = []
    for path in sorted((SRC / "skinfree").rglob("*.py")):
        if path.parent.name == "cli":
            continue
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Attribute) and node.attr in ("ArgumentParser", "add_parser", "add_argument"):
                bad.append(f"{path.relative_to(SRC)}:{node.lineno}: {node.attr}")
    assert not bad, "command-line parsing outside skinfree/cli:\n" + "\n".join(bad)
