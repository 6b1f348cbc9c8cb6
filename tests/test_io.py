"""skinfree.io: reads fail with a one-line SkinfreeError that names the file; a killed writer's temporaries
are swept."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path, read_bytes, read_text, remove_stale_temps


def test_reads_return_the_contents_and_name_the_file_in_their_errors(tmp_path):
    f = tmp_path / "a.txt"
    f.write_bytes(b"x\r\ny\xff")
    assert read_bytes(f) == b"x\r\ny\xff"
    assert read_text(f, encoding="utf-8", errors="replace") == "x\ny\ufffd"  # as Path.read_text decodes
    with pytest.raises(SkinfreeError, match=r"^joint map .*nope\.yaml does not exist$"):
        read_text(tmp_path / "nope.yaml", "joint map")
    with pytest.raises(SkinfreeError, match=r"^cannot read .*: Is a directory$"):
        read_bytes(tmp_path)


def test_a_killed_writers_temporary_is_swept_and_nothing_else(tmp_path):
    target = tmp_path / "a[1].npz"  # glob metacharacters in the name are literal
    code = ("import sys, time; from skinfree.io import atomic_path\n"
            "with atomic_path(sys.argv[1]) as t:\n    t.write_bytes(b'half'); print('w', flush=True); time.sleep(60)\n")
    src = str(Path(__file__).resolve().parents[1] / "src")
    proc = subprocess.Popen([sys.executable, "-c", code, str(target)], stdout=subprocess.PIPE,
                            env=dict(os.environ, PYTHONPATH=src))
    assert proc.stdout.readline().strip() == b"w"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    left = [p.name for p in tmp_path.iterdir()]
    assert len(left) == 1 and left[0].startswith(".a[1].npz.") and not target.exists()
    keep = [tmp_path / "a[1].npz.bak", tmp_path / "b.npz"]
    for p in keep:
        p.write_bytes(b"x")
    with atomic_path(tmp_path / "b.npz") as other:  # another target's live temporary survives
        other.write_bytes(b"y")
        assert remove_stale_temps(target) == 1
        assert other.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(p.name for p in keep)
    assert remove_stale_temps(tmp_path / "missing" / "c.npz") == 0
