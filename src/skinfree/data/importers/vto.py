"""The VTO data set (Santesteban et al., "Learning-Based Animation of Clothing for Virtual Try-On", 2019).

One ``.pkl`` per simulated sequence (ARCSim, CMU motions through SURREAL), named
``<garment>_<subject>_<sequence>.pkl`` (``tshirt_shape00_01_01.pkl``), holding a dict:

==============  ==============================  ======================================================
key             shape                           meaning
==============  ==============================  ======================================================
``shapes``      (T, 10)                         SMPL betas (constant over a sequence)
``poses``       (T, 75)                         72 SMPL axis-angle values, then the (3,) translation
``vertices``    (T, N, 3)                       simulated garment, metres, SMPL's frame (y-up)
``faces``       (F, 3)                          garment triangles
``sequence``    str                             sequence id (CMU ``01_01``)
``subject``     str                             subject id (``shape00``)
``conf``        ARCSim settings                 (``frame_time`` gives the frame rate when present)
==============  ==============================  ======================================================

Files are read with :func:`skinfree.safe_pickle.load_pickle`: a file holding anything but numpy arrays and
plain containers is refused before any of its code can run. The spellings ``pose`` (T, 72) + ``translation``
(T, 3) and ``shape`` are accepted too.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from skinfree.data.importers.common import SequenceData, SourceSequence
from skinfree.errors import SkinfreeError
from skinfree.safe_pickle import load_pickle


def _text(v, default: str) -> str:
    if v is None:
        return default
    if isinstance(v, bytes):
        return v.decode("utf-8", "replace")
    if isinstance(v, np.ndarray) and v.ndim == 0:
        return str(v.item())
    return str(v)


def _fps(conf) -> float | None:
    """Frame rate from ARCSim's ``frame_time`` (seconds per frame) when the configuration gives it."""
    if isinstance(conf, (str, bytes)):
        try:
            conf = json.loads(conf)
        except (ValueError, UnicodeDecodeError):
            return None
    if isinstance(conf, dict):
        ft = conf.get("frame_time")
        try:
            ft = float(ft)
        except (TypeError, ValueError):
            return None
        if np.isfinite(ft) and 0 < ft < 1:
            return 1.0 / ft
    return None


def read_vto_file(path: Path) -> dict:
    """One VTO sequence file, checked.

    Returns:
        {"poses": (T, 24, 3) float32, "transl": (T, 3) float32, "shapes": (T, 10) float32,
        "vertices": (T, N, 3) float32, "faces": (F, 3) int64, "sequence", "subject", "fps" (or None)}.

    Raises:
        SkinfreeError: not a restricted-safe pickle, not a dict, a key missing, wrong shapes, frame counts that
            differ between poses and vertices, non-finite values.
    """
    d = load_pickle(path)
    if not isinstance(d, dict):
        raise SkinfreeError(f"{path} is not a VTO sequence: it holds a {type(d).__name__}, not a dict")

    def get(*names):
        for n in names:
            if n in d:
                return d[n]
        raise SkinfreeError(f"{path} is not a VTO sequence: it has no {names[0]!r} (keys: {', '.join(map(str, d))})")

    def arr(name, v, ndim):
        try:
            a = np.asarray(v, dtype=np.float64)
        except (TypeError, ValueError):
            raise SkinfreeError(f"{path}: {name} is not a numeric array") from None
        if a.ndim != ndim:
            raise SkinfreeError(f"{path}: {name} must have {ndim} dimensions, got shape {a.shape}")
        if not np.isfinite(a).all():
            raise SkinfreeError(f"{path}: {name} holds non-finite values")
        return a

    poses = arr("poses", get("poses", "pose"), 2)
    if poses.shape[1] == 75:
        transl = poses[:, 72:]
    elif poses.shape[1] == 72:
        transl = arr("translation", get("translation", "trans"), 2)
        if transl.shape != (len(poses), 3):
            raise SkinfreeError(f"{path}: translation must be ({len(poses)}, 3), got {transl.shape}")
    else:
        raise SkinfreeError(f"{path}: poses must be (T, 75) (72 SMPL pose values + translation), got {poses.shape}")
    raw_shapes = get("shapes", "shape")
    shapes = arr("shapes", raw_shapes, 2 if np.ndim(raw_shapes) == 2 else 1)
    if shapes.ndim == 1:
        shapes = np.broadcast_to(shapes, (len(poses), len(shapes)))
    verts = arr("vertices", get("vertices"), 3)
    faces = np.asarray(get("faces"))
    t = len(poses)
    if verts.shape[0] != t or shapes.shape[0] != t:
        raise SkinfreeError(f"{path}: frame counts differ: poses {t}, vertices {verts.shape[0]}, shapes {shapes.shape[0]}")
    if t < 2:
        raise SkinfreeError(f"{path}: a sequence needs at least 2 frames, got {t}")
    if verts.shape[2] != 3:
        raise SkinfreeError(f"{path}: vertices must be (T, N, 3), got {verts.shape}")
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise SkinfreeError(f"{path}: faces must be an (F, 3) integer array, got {faces.shape} {faces.dtype}")
    if len(faces) == 0 or faces.min() < 0 or faces.max() >= verts.shape[1]:
        raise SkinfreeError(f"{path}: face indices out of range for {verts.shape[1]} vertices")
    if np.abs(shapes - shapes[:1]).max() > 1e-4:
        raise SkinfreeError(f"{path}: the body shape changes within the sequence (one shape per clip is supported)")
    return {
        "poses": poses[:, :72].reshape(t, 24, 3).astype(np.float32),
        "transl": transl.astype(np.float32),
        "shapes": shapes.astype(np.float32),
        "vertices": verts.astype(np.float32),
        "faces": faces.astype(np.int64),
        "sequence": _text(d.get("sequence"), ""),
        "subject": _text(d.get("subject"), ""),
        "fps": _fps(d.get("conf")),
    }


class VTOReader:
    """Reads a folder (searched recursively) of VTO ``.pkl`` sequences."""

    format = "vto"

    def files(self, root: Path) -> list[Path]:
        return sorted(p for p in root.rglob("*.pkl") if p.is_file())

    def _describe(self, path: Path, d: dict, nb: int) -> SourceSequence:
        parts = path.stem.split("_")
        garment = parts[0] if len(parts) > 1 else "garment"
        subject = d["subject"] or (parts[1] if len(parts) > 2 else "s0")
        sequence = d["sequence"] or ("_".join(parts[2:]) if len(parts) > 2 else path.stem)
        shape = d["shapes"][0]
        if len(shape) < nb:
            raise SkinfreeError(f"{path}: {len(shape)} shape values, the body takes {nb}")
        return SourceSequence(str(path.resolve()), garment, sequence, subject, shape[:nb].copy(),
                              len(d["poses"]), d["fps"])

    def scan(self, root: Path, body) -> list[SourceSequence]:
        if body.model_type != "smpl":
            raise SkinfreeError(f"VTO sequences hold SMPL poses (24 joints): pass --body smpl:PATH, not {body.name}")
        nb = len(body.default_shape())
        return [self._describe(p, read_vto_file(p), nb) for p in self.files(root)]

    def load(self, seq: SourceSequence, body) -> SequenceData:
        d = read_vto_file(Path(seq.source))
        return SequenceData(d["poses"], d["transl"], d["vertices"], d["faces"])
