"""A garment sequence on disk: what ``skinfree predict`` writes and every exporter reads.

File format (``.npz``, written atomically)::

    format          "skinfree-sequence"      (marker; anything else is refused)
    version         1
    name            str
    vertices        (T, N, 3) float32  garment vertices, metres, world frame (z up)
    faces           (F, 3)    int64    garment triangles
    fps             float              frames per second
    gt_vertices     (T, N, 3) float32  optional ground truth of the same garment
    body_vertices   (T, V, 3) float32  optional posed body
    body_faces      (G, 3)    int64    optional, present exactly when body_vertices is
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_save_npz, load_npz

SEQUENCE_FORMAT = "skinfree-sequence"
SEQUENCE_VERSION = 1


def _points(a, what: str, frames: int | None = None, count: int | None = None) -> np.ndarray:
    try:
        a = np.asarray(a, dtype=np.float32)
    except (TypeError, ValueError) as e:
        raise SkinfreeError(f"{what} is not a numeric array ({e})") from None
    if a.ndim != 3 or a.shape[2] != 3 or a.shape[0] == 0 or a.shape[1] == 0:
        raise SkinfreeError(f"{what} must have shape (T, N, 3) with T, N > 0, got {a.shape}")
    if frames is not None and a.shape[0] != frames:
        raise SkinfreeError(f"{what} has {a.shape[0]} frames, expected {frames}")
    if count is not None and a.shape[1] != count:
        raise SkinfreeError(f"{what} has {a.shape[1]} vertices, expected {count}")
    if not np.isfinite(a).all():
        bad = np.unique(np.nonzero(~np.isfinite(a).all(axis=(1, 2)))[0])
        raise SkinfreeError(f"{what} has non-finite values (frames {bad[:5].tolist()}{'...' if len(bad) > 5 else ''})")
    return np.ascontiguousarray(a)


def _faces(f, what: str, num_vertices: int) -> np.ndarray:
    try:
        f = np.asarray(f)
    except (TypeError, ValueError) as e:
        raise SkinfreeError(f"{what} is not an integer array ({e})") from None
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] == 0:
        raise SkinfreeError(f"{what} must have shape (F, 3) with F > 0, got {f.shape}")
    if not np.issubdtype(f.dtype, np.integer):
        if not (np.issubdtype(f.dtype, np.floating) and np.isfinite(f).all() and (f == np.round(f)).all()):
            raise SkinfreeError(f"{what} must hold integer vertex indices (got {f.dtype})")
    f = f.astype(np.int64)
    if f.min() < 0 or f.max() >= num_vertices:
        raise SkinfreeError(f"{what} index vertices outside [0, {num_vertices}) (min {f.min()}, max {f.max()})")
    return np.ascontiguousarray(f)


@dataclass
class GarmentSequence:
    """An animated garment (predicted or simulated), optionally with its ground truth and the body.

    Attributes:
        vertices: (T, N, 3) float32 garment vertices, metres, world frame (z up, body faces -y).
        faces: (F, 3) int64 garment triangles.
        fps: frames per second (> 0).
        gt_vertices: (T, N, 3) float32 ground-truth garment (same topology), or None.
        body_vertices: (T, V, 3) float32 posed body, or None.
        body_faces: (G, 3) int64 body triangles; given exactly when ``body_vertices`` is.
        name: free text (clip id...), used to name exported files.

    Every field is checked on construction (shapes, finite values, index ranges); a mistake raises
    :class:`SkinfreeError`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    fps: float
    gt_vertices: np.ndarray | None = None
    body_vertices: np.ndarray | None = None
    body_faces: np.ndarray | None = None
    name: str = "garment"

    def __post_init__(self) -> None:
        self.vertices = _points(self.vertices, "vertices")
        t, n = self.vertices.shape[:2]
        self.faces = _faces(self.faces, "faces", n)
        try:
            self.fps = float(self.fps)
        except (TypeError, ValueError):
            raise SkinfreeError(f"fps must be a number, got {self.fps!r}") from None
        if not (np.isfinite(self.fps) and self.fps > 0):
            raise SkinfreeError(f"fps must be positive, got {self.fps}")
        if self.gt_vertices is not None:
            self.gt_vertices = _points(self.gt_vertices, "gt_vertices", t, n)
        if (self.body_vertices is None) != (self.body_faces is None):
            raise SkinfreeError("body_vertices and body_faces must be given together")
        if self.body_vertices is not None:
            self.body_vertices = _points(self.body_vertices, "body_vertices", t)
            self.body_faces = _faces(self.body_faces, "body_faces", self.body_vertices.shape[1])
        self.name = str(self.name)

    @property
    def num_frames(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[1])

    @property
    def has_gt(self) -> bool:
        return self.gt_vertices is not None

    @property
    def has_body(self) -> bool:
        return self.body_vertices is not None

    def errors_mm(self) -> np.ndarray:
        """(T, N) float32 per-vertex distance between prediction and ground truth, millimetres."""
        if self.gt_vertices is None:
            raise SkinfreeError(f"sequence {self.name!r} has no ground truth to compare with")
        return (np.linalg.norm(self.vertices - self.gt_vertices, axis=-1) * 1000.0).astype(np.float32)

    # -- files ---------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the sequence to ``path`` (``.npz``) atomically; returns the path."""
        path = Path(path)
        arrays = dict(
            format=np.array(SEQUENCE_FORMAT),
            version=np.array(SEQUENCE_VERSION),
            name=np.array(self.name),
            vertices=self.vertices,
            faces=self.faces,
            fps=np.array(self.fps),
        )
        if self.gt_vertices is not None:
            arrays["gt_vertices"] = self.gt_vertices
        if self.body_vertices is not None:
            arrays["body_vertices"] = self.body_vertices
            arrays["body_faces"] = self.body_faces
        atomic_save_npz(path, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> "GarmentSequence":
        """Read a sequence written by :meth:`save`; a one-line :class:`SkinfreeError` for any bad file."""
        path = Path(path)
        if path.is_dir():
            raise SkinfreeError(f"{path} is a folder, not a sequence file")
        z = load_npz(path)
        if "format" not in z or str(z["format"]) != SEQUENCE_FORMAT:
            raise SkinfreeError(f"{path} is not a skinfree sequence file (no '{SEQUENCE_FORMAT}' marker)")
        version = int(z.get("version", -1))
        if version != SEQUENCE_VERSION:
            raise SkinfreeError(f"{path} is sequence format version {version}; this skinfree reads {SEQUENCE_VERSION}")
        missing = [k for k in ("vertices", "faces", "fps") if k not in z]
        if missing:
            raise SkinfreeError(f"{path} lacks {', '.join(missing)}")
        try:
            return cls(
                vertices=z["vertices"],
                faces=z["faces"],
                fps=float(z["fps"]),
                gt_vertices=z.get("gt_vertices"),
                body_vertices=z.get("body_vertices"),
                body_faces=z.get("body_faces"),
                name=str(z["name"]) if "name" in z else path.stem,
            )
        except SkinfreeError as e:
            raise SkinfreeError(f"{path}: {e}") from None

    @classmethod
    def from_clip(cls, dataset, clip_id: str) -> "GarmentSequence":
        """The simulated clip ``clip_id`` of a :class:`~skinfree.data.dataset.GarmentDataset` as a sequence.

        ``vertices`` are the simulated (ground-truth) garment; ``gt_vertices`` is left empty (comparing the
        simulation with itself says nothing); the posed body is rebuilt from the clip's motion.
        """
        clip = dataset.load_clip(clip_id)
        template = dataset.template(clip.template)
        body = dataset.body()
        body_v = dataset.body_vertices(clip)
        return cls(
            vertices=clip.garment_vertices,
            faces=template.faces,
            fps=clip.motion.fps,
            body_vertices=np.asarray(body_v.detach().cpu().numpy() if hasattr(body_v, "detach") else body_v),
            body_faces=np.asarray(body.faces.cpu().numpy() if hasattr(body.faces, "cpu") else body.faces),
            name=clip_id,
        )
