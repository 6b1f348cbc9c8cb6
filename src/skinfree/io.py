"""Atomic file writes (a crash or a full disk never leaves a partial file behind) and reads that fail with a
one-line :class:`SkinfreeError`."""

from __future__ import annotations

import contextlib
import glob
import io
import json
import os
import tempfile
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

from skinfree.errors import SkinfreeError


def _temp_affixes(path: Path) -> tuple[str, str]:
    """How :func:`atomic_path` names the temporaries of ``path`` (dot-named, so listings skip them)."""
    return f".{path.name}.", ".tmp" + path.suffix


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    On any exception the temporary file is removed and ``path`` is left untouched.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    prefix, suffix = _temp_affixes(path)
    fd, tmp = tempfile.mkstemp(prefix=prefix, suffix=suffix, dir=path.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        with open(tmp_path, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp_path, 0o644)  # mkstemp makes 0600; outputs are meant to be shared
        os.replace(tmp_path, path)
    except OSError as e:
        tmp_path.unlink(missing_ok=True)
        raise SkinfreeError(f"cannot write {path}: {e.strerror or e}") from e
    except BaseException:
        tmp_path.unlink(missing_ok=True)
        raise


def remove_stale_temps(path: str | os.PathLike) -> int:
    """Remove the temporaries a killed writer of ``path`` left behind (a SIGKILL skips :func:`atomic_path`'s
    cleanup). Only for targets that one process owns: another writer's live temporary would go too.

    Returns how many were removed.
    """
    path = Path(path)
    prefix, suffix = _temp_affixes(path)
    stale = list(path.parent.glob(f"{glob.escape(prefix)}*{glob.escape(suffix)}"))
    for p in stale:
        p.unlink(missing_ok=True)
    return len(stale)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    atomic_write_bytes(path, text.encode("utf-8"))


def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    """Write ``obj`` as indented JSON to ``path`` atomically."""
    atomic_write_text(path, json.dumps(obj, indent=2, sort_keys=True) + "\n")


def atomic_save_npz(path: str | os.PathLike, **arrays: np.ndarray) -> None:
    """Save arrays to a compressed ``.npz`` atomically."""
    buf = io.BytesIO()
    np.savez_compressed(buf, **arrays)
    atomic_write_bytes(path, buf.getvalue())


def atomic_write_with(path: str | os.PathLike, writer: Callable[[Path], None]) -> None:
    """Call ``writer(tmp_path)`` and rename the result onto ``path`` atomically."""
    with atomic_path(path) as tmp:
        writer(tmp)


def read_bytes(path: str | os.PathLike, what: str = "") -> bytes:
    """The contents of ``path``; a missing or unreadable file is a one-line :class:`SkinfreeError`.

    ``what`` names the file in that message: ``what="joint map"`` -> ``joint map x.yaml does not exist``.
    """
    return _read(path, what, Path.read_bytes)


def read_text(path: str | os.PathLike, what: str = "", *, encoding: str | None = None,
              errors: str | None = None) -> str:
    """The text of ``path`` (decoded as :meth:`pathlib.Path.read_text` does), with :func:`read_bytes`'s errors."""
    return _read(path, what, lambda p: p.read_text(encoding=encoding, errors=errors))


def _read(path: str | os.PathLike, what: str, read: Callable[[Path], Any]) -> Any:
    path = Path(path)
    label = f"{what} {path}" if what else str(path)
    try:
        return read(path)
    except FileNotFoundError:
        raise SkinfreeError(f"{label} does not exist") from None
    except OSError as e:
        raise SkinfreeError(f"cannot read {label}: {e.strerror or e}") from None


def read_json(path: str | os.PathLike) -> Any:
    """Read JSON, turning a missing or corrupt file into a one-line :class:`SkinfreeError`."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise SkinfreeError(f"{path} does not exist") from None
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SkinfreeError(f"{path} is not valid JSON ({e})") from None


def load_npz(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Load every array of an ``.npz`` into memory, with a one-line error if it is unreadable."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise SkinfreeError(f"{path} does not exist") from None
    except Exception as e:  # zipfile.BadZipFile, ValueError, EOFError...
        raise SkinfreeError(f"{path} is corrupt or not an npz file ({type(e).__name__}: {e})") from None
