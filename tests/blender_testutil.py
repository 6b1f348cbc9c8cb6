"""Real Blender (``bpy``) for the tests: where its Python is, and ``blender_check.py`` run under it.

bpy pins numpy < 2, so it does not live in the test environment: ``.ci/run`` puts it in ``.venv/blender``
and exports ``SKINFREE_BLENDER_PYTHON``. Without any Python that has bpy the tests that need it are skipped,
except under CI, where they fail: there, a skip would hide that the Blender checks never ran.
"""

from __future__ import annotations

import importlib.util
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from skinfree.viz.export import BLENDER_PYTHON_ENV

REPO = Path(__file__).resolve().parent.parent
CHECK = Path(__file__).with_name("blender_check.py")
LOCAL_BLENDER_PYTHON = REPO / ".venv" / "blender" / "bin" / "python"  # where .ci/run installs bpy


def blender_python(monkeypatch: pytest.MonkeyPatch) -> str:
    """A Python that has bpy, also set as ``SKINFREE_BLENDER_PYTHON`` for the export; skips without one."""
    python = os.environ.get(BLENDER_PYTHON_ENV)
    if not python and LOCAL_BLENDER_PYTHON.exists():
        python = str(LOCAL_BLENDER_PYTHON)
    if not python and importlib.util.find_spec("bpy") is not None:
        python = sys.executable
    if not python:
        why = (f"no Python with bpy (Blender as a module): pip install 'skinfree[abc]', or set {BLENDER_PYTHON_ENV}"
               " (.ci/run installs it in .venv/blender)")
        if os.environ.get("CI"):
            pytest.fail(why)
        pytest.skip(why)
    monkeypatch.setenv(BLENDER_PYTHON_ENV, python)
    return python


def blender_check(python: str, files: list[tuple[str, Path, list[str]]], fps: float, frame: int,
                  tmp_path: Path) -> list[dict]:
    """Import each (kind, path, parts) in a fresh Blender scene at ``fps``; the reports of blender_check.py."""
    spec, out = tmp_path / "blender_spec.json", tmp_path / "blender_report.json"
    spec.write_text(json.dumps({"fps": fps, "frame": frame,
                                "files": [{"kind": k, "path": str(p), "parts": parts} for k, p, parts in files]}))
    r = subprocess.run([python, "-I", str(CHECK), str(spec), str(out)], capture_output=True, text=True,
                       timeout=300, check=False)
    assert r.returncode == 0, f"Blender check failed:\n{r.stdout[-3000:]}\n{r.stderr[-3000:]}"
    return json.loads(out.read_text())
