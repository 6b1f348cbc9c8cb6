"""A garment template: the rest-pose mesh that is always rasterised, plus its metadata."""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.geometry.mesh import mesh_edges
from skinfree.io import atomic_save_npz, load_npz

GARMENT_TYPES = ("tshirt", "pants", "skirt", "dress", "custom")


@dataclass
class GarmentTemplate:
    """A garment mesh at the body's rest pose.

    Attributes:
        name: unique name within a dataset, e.g. ``"tshirt"`` or ``"dress_v2"``.
        garment_type: one of :data:`GARMENT_TYPES`; picks fusion weights and contact settings.
        vertices: (N, 3) float32 rest-pose positions in metres.
        faces: (F, 3) int64 triangles.
        pins: (P,) int64 vertex indices attached to the body (waistband, collar); may be empty.
        pin_body_vertices: (P,) int64 body vertex each pin follows.
        loose: whether the garment needs full-surface body contact (skirt, dress).
        body_shape: (S,) float32 body shape the template was fitted to.
        units: always ``"m"``.
        rest_shape: (N, 3) float32 the sewn shape whose edge lengths and angles are the cloth's rest state,
            when ``vertices`` is that shape draped under gravity; None when they are the same.
        fabric: fabric name (see :mod:`skinfree.sim.fabric`); None picks the garment type's default.
    """

    name: str
    garment_type: str
    vertices: np.ndarray
    faces: np.ndarray
    pins: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    pin_body_vertices: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    loose: bool = False
    body_shape: np.ndarray | None = None
    units: str = "m"
    rest_shape: np.ndarray | None = None
    fabric: str | None = None

    def __post_init__(self) -> None:
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float32)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64)
        self.pins = np.asarray(self.pins, dtype=np.int64).reshape(-1)
        self.pin_body_vertices = np.asarray(self.pin_body_vertices, dtype=np.int64).reshape(-1)
        if self.garment_type not in GARMENT_TYPES:
            raise SkinfreeError(f"unknown garment type {self.garment_type!r} (known: {', '.join(GARMENT_TYPES)})")
        if self.vertices.ndim != 2 or self.vertices.shape[1] != 3 or len(self.vertices) == 0:
            raise SkinfreeError(f"garment {self.name!r}: vertices must be a non-empty (N, 3) array")
        if not np.isfinite(self.vertices).all():
            raise SkinfreeError(f"garment {self.name!r} has non-finite vertices")
        if self.faces.ndim != 2 or self.faces.shape[1] != 3 or len(self.faces) == 0:
            raise SkinfreeError(f"garment {self.name!r}: faces must be a non-empty (F, 3) array")
        if self.faces.min() < 0 or self.faces.max() >= len(self.vertices):
            raise SkinfreeError(f"garment {self.name!r}: face indices out of range")
        if len(self.pins) != len(self.pin_body_vertices):
            raise SkinfreeError(f"garment {self.name!r}: pins and pin_body_vertices differ in length")
        if self.body_shape is not None:
            self.body_shape = np.asarray(self.body_shape, dtype=np.float32)
        if self.rest_shape is not None:
            self.rest_shape = np.ascontiguousarray(self.rest_shape, dtype=np.float32)
            if self.rest_shape.shape != self.vertices.shape or not np.isfinite(self.rest_shape).all():
                raise SkinfreeError(f"garment {self.name!r}: rest_shape must be a finite {self.vertices.shape} array")

    @property
    def num_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def sewn_vertices(self) -> np.ndarray:
        """(N, 3) the cloth's rest state: :attr:`rest_shape`, or the vertices when it is not set."""
        return self.vertices if self.rest_shape is None else self.rest_shape

    def edges(self) -> np.ndarray:
        """(E, 2) int64 unique undirected edges."""
        return mesh_edges(self.faces)

    def save(self, path: str | os.PathLike) -> None:
        """Write to ``path`` (``.npz``; metadata as a JSON string) atomically."""
        meta = {
            "name": self.name,
            "garment_type": self.garment_type,
            "loose": bool(self.loose),
            "units": self.units,
            "fabric": self.fabric,
        }
        arrays = dict(
            meta=np.array(json.dumps(meta)),
            vertices=self.vertices,
            faces=self.faces,
            pins=self.pins,
            pin_body_vertices=self.pin_body_vertices,
        )
        if self.body_shape is not None:
            arrays["body_shape"] = self.body_shape
        if self.rest_shape is not None:
            arrays["rest_shape"] = self.rest_shape
        atomic_save_npz(path, **arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "GarmentTemplate":
        z = load_npz(path)
        if "meta" not in z or "vertices" not in z:
            raise SkinfreeError(f"{path} is not a garment template")
        meta = json.loads(str(z["meta"]))
        return cls(
            name=meta["name"],
            garment_type=meta["garment_type"],
            vertices=z["vertices"],
            faces=z["faces"],
            pins=z["pins"],
            pin_body_vertices=z["pin_body_vertices"],
            loose=bool(meta.get("loose", False)),
            body_shape=z.get("body_shape"),
            units=meta.get("units", "m"),
            rest_shape=z.get("rest_shape"),
            fabric=meta.get("fabric"),
        )

    def to_trimesh(self, vertices: np.ndarray | None = None):
        """A ``trimesh.Trimesh`` of this topology with ``vertices`` (N, 3) (the template if omitted)."""
        import trimesh

        v = self.vertices if vertices is None else np.asarray(vertices)
        return trimesh.Trimesh(v, self.faces, process=False)


def template_path(dataset_dir: str | os.PathLike, name: str) -> Path:
    """Where a dataset keeps the template called ``name``."""
    return Path(dataset_dir) / "templates" / f"{name}.npz"
