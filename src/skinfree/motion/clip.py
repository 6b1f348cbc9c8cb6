"""A motion clip: per-frame bone rotations (axis-angle) and a root translation, at a frame rate."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_save_npz, load_npz


@dataclass
class MotionClip:
    """A body motion.

    Attributes:
        name: stable clip name, e.g. ``"walk_01"``; dataset splits refer to clips by it.
        poses: (T, J, 3) float32 axis-angle rotations in radians, one per bone, in the body model's
            pose parameterisation (for anny: world-aligned axes at each bone head, chained).
        root_translation: (T, 3) float32 world translation of the root in metres.
        fps: frames per second.
        bone_names: the J bone names ``poses`` is ordered by.
    """

    name: str
    poses: np.ndarray
    root_translation: np.ndarray
    fps: float
    bone_names: list[str]

    def __post_init__(self) -> None:
        self.poses = np.asarray(self.poses, dtype=np.float32)
        self.root_translation = np.asarray(self.root_translation, dtype=np.float32)
        if self.poses.ndim != 3 or self.poses.shape[2] != 3:
            raise SkinfreeError(f"motion {self.name!r}: poses must be (T, J, 3), got {self.poses.shape}")
        t, j, _ = self.poses.shape
        if t == 0:
            raise SkinfreeError(f"motion {self.name!r} has no frames")
        if j != len(self.bone_names):
            raise SkinfreeError(
                f"motion {self.name!r}: poses have {j} bones but {len(self.bone_names)} bone names are given"
            )
        if self.root_translation.shape != (t, 3):
            raise SkinfreeError(
                f"motion {self.name!r}: root_translation must be ({t}, 3), got {self.root_translation.shape}"
            )
        if not (np.isfinite(self.poses).all() and np.isfinite(self.root_translation).all()):
            raise SkinfreeError(f"motion {self.name!r} holds non-finite values")
        if not self.fps > 0:
            raise SkinfreeError(f"motion {self.name!r}: fps must be positive, got {self.fps}")

    @property
    def num_frames(self) -> int:
        return int(self.poses.shape[0])

    def save(self, path: str | os.PathLike, **extra: np.ndarray) -> None:
        """Write the clip to ``path`` (``.npz``) atomically, with ``extra`` arrays beside it (ignored by
        :meth:`load`)."""
        atomic_save_npz(
            path,
            name=np.array(self.name),
            poses=self.poses,
            root_translation=self.root_translation,
            fps=np.array(self.fps, dtype=np.float64),
            bone_names=np.array(self.bone_names),
            **extra,
        )

    @classmethod
    def load(cls, path: str | os.PathLike) -> "MotionClip":
        """Read a clip written by :meth:`save`."""
        z = load_npz(path)
        missing = {"poses", "root_translation", "fps", "bone_names"} - set(z)
        if missing:
            raise SkinfreeError(f"{path} is not a motion clip (missing {', '.join(sorted(missing))})")
        name = str(z["name"]) if "name" in z else Path(path).stem
        return cls(name, z["poses"], z["root_translation"], float(z["fps"]), [str(b) for b in z["bone_names"]])

    def check_bones(self, bone_names: list[str]) -> None:
        """Raise a one-line error unless this clip's bones are exactly ``bone_names``."""
        if list(self.bone_names) != list(bone_names):
            extra = sorted(set(self.bone_names) - set(bone_names))[:3]
            missing = sorted(set(bone_names) - set(self.bone_names))[:3]
            raise SkinfreeError(
                f"motion {self.name!r} has bones that do not match the body "
                f"({len(self.bone_names)} vs {len(bone_names)}; unknown: {extra}, missing: {missing})"
            )
