"""The body-model interface every backend (anny now, SMPL later) satisfies."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np
import torch


@dataclass
class BodyOutput:
    """A batch of posed bodies.

    Attributes:
        vertices: (T, V, 3) float32 posed vertices in metres.
        bone_transforms: (T, J, 4, 4) float32 world transforms of the bones.
        root_transform: (T, 4, 4) float32 global rotation and translation of the body (the frame that
            normalises garment and body vertices).
    """

    vertices: torch.Tensor
    bone_transforms: torch.Tensor
    root_transform: torch.Tensor


class BodyModel(ABC):
    """A parametric human body: shape parameters + per-bone poses -> posed mesh.

    Conventions: metres, float32, z-up, the body faces -y. Poses are (T, J, 3) axis-angle radians in the
    backend's own parameterisation, plus a (T, 3) root translation.
    """

    name: str
    # set by each backend's __init__; read through the properties below
    _bones: list[str]
    _faces: torch.Tensor
    _weights: torch.Tensor

    @property
    def bone_names(self) -> list[str]:
        """The J bone names, in pose order."""
        return self._bones

    @property
    def faces(self) -> torch.Tensor:
        """(F, 3) int64 triangle indices."""
        return self._faces

    @property
    def skinning_weights(self) -> torch.Tensor:
        """(V, J) float32 dense linear-blend-skinning weights; rows sum to 1."""
        return self._weights

    @property
    @abstractmethod
    def shape_names(self) -> list[str]:
        """Names of the shape parameters, in the order of a shape vector."""

    @abstractmethod
    def default_shape(self) -> np.ndarray:
        """(S,) float32 the average shape."""

    @abstractmethod
    def forward(
        self,
        poses: torch.Tensor,
        root_translation: torch.Tensor | None = None,
        shape: np.ndarray | torch.Tensor | None = None,
    ) -> BodyOutput:
        """Pose the body.

        Args:
            poses: (T, J, 3) axis-angle radians.
            root_translation: (T, 3) metres, zero if omitted.
            shape: (S,) shape parameters, :meth:`default_shape` if omitted.
        """

    def rest_vertices(self, shape: np.ndarray | torch.Tensor | None = None) -> torch.Tensor:
        """(V, 3) float32 vertices at the rest pose for ``shape``."""
        j = len(self.bone_names)
        return self.forward(torch.zeros(1, j, 3), None, shape).vertices[0]

    @property
    def num_vertices(self) -> int:
        return int(self.skinning_weights.shape[0])

    def bone_index(self, name: str) -> int:
        try:
            return self.bone_names.index(name)
        except ValueError:
            raise KeyError(f"body {self.name!r} has no bone {name!r}") from None

    # name parts of hand bones across rigs (anny: wrist.L, metacarpal1.L, finger2-3.L; SMPL: left_wrist,
    # left_hand, left_index1 ...)
    HAND_BONE_PARTS = ("wrist", "hand", "metacarpal", "finger", "thumb", "index", "middle", "ring", "pinky")

    def hand_faces(self) -> np.ndarray:
        """(F,) bool: triangles whose three vertices are skinned mostly to hand bones (wrist and below).

        The cloth simulator leaves these out of collisions: fingers swinging through a skirt or a hem
        caught the cloth between them and tore it (stretch 3x within two frames of a CMU walk)."""
        hand = np.array([any(k in b.lower() for k in self.HAND_BONE_PARTS) for b in self.bone_names])
        dominant = self.skinning_weights.argmax(1).cpu().numpy()
        return hand[dominant][self.faces.cpu().numpy()].all(1)

