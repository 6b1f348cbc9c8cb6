"""The CLOTH3D data set (Bertiche et al., "CLOTH3D: Clothed 3D Humans", ECCV 2020).

One folder per sequence (``<sample>/``), as its starter kit reads it:

* ``info.mat``: ``poses`` (72, T) SMPL axis-angle, ``shape`` (10,) betas, ``trans`` (3, T) metres,
  ``gender`` (0 female, 1 male), ``outfit`` (a struct with one field per garment: ``Tshirt``, ``Trousers``...),
  ``zrot`` (a rotation about the vertical applied to the whole scene; a rigid turn of body and garment alike,
  so it is left out);
* ``<Garment>.obj``: the garment's rest mesh (its faces; quads are split into triangles);
* ``<Garment>.pc16``: the garment's vertices over time, a PC2 point cache of float16 values (header:
  ``POINTCACHE2\\0``, version, points, start frame, sample rate, samples), relative to the body's root.

In the starter kit the body is ``smpl(pose, shape) - J0 + trans`` (J0: the rest pelvis joint) and the garment
``pc16 + trans``; so SMPL's own translation is ``trans - J0``. Each garment of each sequence becomes one
template (``<sample>_<garment>``) with one clip; sequences whose gender differs from the body model's (when the
model file says its gender) are left out.
"""

from __future__ import annotations

import logging
import struct
from pathlib import Path

import numpy as np
import torch

from skinfree.data.importers.common import SequenceData, SourceSequence
from skinfree.errors import SkinfreeError

log = logging.getLogger("skinfree")
_PC2_SIGN = b"POINTCACHE2\0"


def read_pc16(path: Path) -> np.ndarray:
    """(T, N, 3) float32 vertices of a ``.pc16`` (float16) or ``.pc2`` (float32) point cache."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise SkinfreeError(f"cannot read {path}: {e.strerror or e}") from None
    if len(data) < 32 or data[:12] != _PC2_SIGN:
        raise SkinfreeError(f"{path} is not a PC2 point cache (no POINTCACHE2 header)")
    _version, n, _start, _rate, t = struct.unpack("<iiffi", data[12:32])
    dtype = np.float16 if path.suffix.lower() == ".pc16" else np.float32
    size = n * t * 3 * np.dtype(dtype).itemsize
    if n <= 0 or t <= 0 or len(data) - 32 < size:
        raise SkinfreeError(f"{path}: the header says {t} frames of {n} points, the file is too short for that")
    v = np.frombuffer(data[32 : 32 + size], dtype=dtype).astype(np.float32).reshape(t, n, 3)
    if not np.isfinite(v).all():
        raise SkinfreeError(f"{path} holds non-finite vertices")
    return v


def read_obj_faces(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """(faces (F, 3) int64, vertices (N, 3) float32) of an ``.obj``; polygons are fanned into triangles."""
    faces = []
    try:
        text = path.read_text(errors="replace")
    except OSError as e:
        raise SkinfreeError(f"cannot read {path}: {e.strerror or e}") from None
    nv = 0
    verts = []
    for line in text.splitlines():
        if line.startswith("v "):
            nv += 1
            try:
                verts.append([float(x) for x in line.split()[1:4]])
            except ValueError:
                raise SkinfreeError(f"{path}: bad vertex line {line[:60]!r}") from None
        elif line.startswith("f "):
            try:
                idx = [int(tok.split("/")[0]) for tok in line.split()[1:]]
            except ValueError:
                raise SkinfreeError(f"{path}: bad face line {line[:60]!r}") from None
            idx = [i - 1 if i > 0 else nv + i for i in idx]
            faces += [[idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1)]
    f = np.array(faces, np.int64).reshape(-1, 3)
    if len(f) == 0 or f.min() < 0 or f.max() >= nv or len(verts) != nv or not np.isfinite(verts).all():
        raise SkinfreeError(f"{path}: no faces, or face indices out of range for {nv} vertices")
    return f, np.array(verts, np.float32)


def read_info(path: Path) -> dict:
    """The fields of a CLOTH3D ``info.mat`` skinfree uses, checked.

    Returns:
        {"poses": (T, 24, 3), "shape": (10,), "trans": (T, 3), "gender": "female"|"male", "garments": [names]}.
    """
    import scipy.io

    try:
        m = scipy.io.loadmat(str(path), squeeze_me=True, struct_as_record=False)
    except FileNotFoundError:
        raise SkinfreeError(f"{path} does not exist") from None
    except Exception as e:
        raise SkinfreeError(f"{path} is not a readable .mat file ({type(e).__name__}: {e})") from None
    for k in ("poses", "shape", "trans", "outfit"):
        if k not in m:
            raise SkinfreeError(f"{path} is not a CLOTH3D info file: it has no {k!r}")
    poses = np.asarray(m["poses"], np.float64)
    if poses.ndim == 1:
        poses = poses[:, None]
    trans = np.asarray(m["trans"], np.float64)
    if trans.ndim == 1:
        trans = np.repeat(trans[:, None], poses.shape[1], 1)
    if poses.shape[0] != 72 or trans.shape != (3, poses.shape[1]):
        raise SkinfreeError(f"{path}: poses must be (72, T) and trans (3, T), got {poses.shape} and {trans.shape}")
    shape = np.asarray(m["shape"], np.float64).reshape(-1)
    if not (np.isfinite(poses).all() and np.isfinite(trans).all() and np.isfinite(shape).all()):
        raise SkinfreeError(f"{path} holds non-finite values")
    outfit = m["outfit"]
    names = list(getattr(outfit, "_fieldnames", []) or [])
    if not names:
        raise SkinfreeError(f"{path}: the outfit names no garment")
    t = poses.shape[1]
    return {"poses": poses.T.reshape(t, 24, 3).astype(np.float32), "shape": shape.astype(np.float32),
            "trans": trans.T.astype(np.float32), "gender": "male" if int(np.asarray(m.get("gender", 0))) else "female",
            "garments": names}


class Cloth3DReader:
    """Reads a folder of CLOTH3D sequence folders (each holding ``info.mat``), searched recursively."""

    format = "cloth3d"

    def files(self, root: Path) -> list[Path]:
        out = []
        for info in sorted(root.rglob("info.mat")):
            out.append(info)
            out += sorted(p for p in info.parent.iterdir() if p.suffix.lower() in (".obj", ".pc16"))
        return out

    def scan(self, root: Path, body) -> list[SourceSequence]:
        if body.model_type != "smpl":
            raise SkinfreeError(f"CLOTH3D sequences hold SMPL poses (24 joints): pass --body smpl:PATH, not {body.name}")
        nb = len(body.default_shape())
        out, skipped = [], 0
        for info_path in sorted(root.rglob("info.mat")):
            d = read_info(info_path)
            if body.gender in ("female", "male") and d["gender"] != body.gender:
                skipped += 1
                continue
            folder = info_path.parent
            for g in d["garments"]:
                pc, obj = folder / f"{g}.pc16", folder / f"{g}.obj"
                for p in (pc, obj):
                    if not p.exists():
                        raise SkinfreeError(f"{folder}: the outfit names {g} but {p.name} is missing")
                v = read_pc16(pc)
                faces, rest = read_obj_faces(obj)
                if len(v) != len(d["poses"]):
                    raise SkinfreeError(f"{folder}: frame counts differ: poses {len(d['poses'])}, {pc.name} {len(v)}")
                if v.shape[1] != len(rest):
                    raise SkinfreeError(f"{folder}: {pc.name} has {v.shape[1]} vertices, {obj.name} {len(rest)}")
                if len(v) < 2:
                    raise SkinfreeError(f"{folder}: a sequence needs at least 2 frames, got {len(v)}")
                out.append(SourceSequence(str(folder.resolve()), f"{folder.name}_{g}".lower(), folder.name,
                                          folder.name, d["shape"][:nb].copy(), len(v), 30.0, g))
        if skipped:
            log.warning("left out %d CLOTH3D sequences of the other gender than %s", skipped, body.file.name)
        return out

    def load(self, seq: SourceSequence, body) -> SequenceData:
        folder = Path(seq.source)
        d = read_info(folder / "info.mat")
        v = read_pc16(folder / f"{seq.key}.pc16")
        faces, rest = read_obj_faces(folder / f"{seq.key}.obj")
        # SMPL's translation: the starter kit's body is smpl - J0 + trans
        j0 = body.model_frame(torch.zeros(1, 24, 3), seq.shape)[3][0].cpu().numpy()
        return SequenceData(d["poses"], d["trans"] - j0, v + d["trans"][:, None], faces, rest_garment=rest)
