"""anny as the retargeting target: its rest skeleton (bone heads, axes, the floor it stands on) and its posed
bones (heads and world rotations from its actual forward pass)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from skinfree.errors import SkinfreeError


@dataclass
class AnnyRest:
    """anny's rest skeleton, metres, our axes.

    Attributes:
        names, parents: B bone names and parent indices (-1 for the root).
        heads: (B, 3) rest bone heads.
        axes: (B, 3) rest bone y axes (the head -> tail direction).
        rotations: (B, 3, 3) rest bone rotations (world).
        sole_z: height of the lowest rest vertex (the floor anny stands on).
    """

    names: list[str]
    parents: list[int]
    heads: np.ndarray
    axes: np.ndarray
    rotations: np.ndarray
    sole_z: float

    def index(self) -> dict[str, int]:
        """{bone name: index}."""
        return {b: i for i, b in enumerate(self.names)}


def anny_rest(body) -> AnnyRest:
    """The rest skeleton of ``body`` (the anny :class:`~skinfree.body.BodyModel`, default shape)."""
    if not hasattr(body, "bone_parents"):
        raise SkinfreeError(f"retargeting needs the anny body, got {getattr(body, 'name', type(body).__name__)}")
    j = len(body.bone_names)
    out = body.forward(torch.zeros(1, j, 3))
    p = out.bone_transforms[0].double().cpu().numpy()
    return AnnyRest(list(body.bone_names), list(body.bone_parents), p[:, :3, 3], p[:, :3, 1], p[:, :3, :3],
                    float(out.vertices[0, :, 2].min()))


def posed_bones(body, poses: np.ndarray, trans: np.ndarray, rest: AnnyRest,
                chunk: int = 128) -> tuple[np.ndarray, np.ndarray]:
    """anny's posed bone heads (T, B, 3) metres and world rotations from rest (T, B, 3, 3), from its forward
    pass with ``poses`` (T, B, 3) axis-angle and root translation ``trans`` (T, 3) metres."""
    heads, rots = [], []
    for i in range(0, len(poses), chunk):
        o = body.forward(torch.as_tensor(poses[i : i + chunk]), torch.as_tensor(trans[i : i + chunk]))
        bt = o.bone_transforms.double().cpu().numpy()
        heads.append(bt[:, :, :3, 3])
        rots.append(bt[:, :, :3, :3] @ np.swapaxes(rest.rotations, -1, -2))
    return np.concatenate(heads), np.concatenate(rots)
