"""The anny body model (MakeHuman-based, Apache-2.0; data ships inside the wheel)."""

from __future__ import annotations

import functools

import numpy as np
import roma
import torch

from skinfree._warp import init_warp
from skinfree.body.base import BodyModel, BodyOutput
from skinfree.body.smpl_body import get_smpl_body, is_smpl_spec
from skinfree.errors import SkinfreeError

# The pelvis-level bone whose transform defines the body's global frame.
_ROOT_BONE = "root"


class AnnyBody(BodyModel):
    """anny in float32 with its default ``local-ref`` pose parameterisation.

    Shape vector: (gender, age, muscle, weight, height, proportions), each in [0, 1], 0.5 is average.
    """

    name = "anny"

    def __init__(self, device: str | torch.device = "cpu") -> None:
        init_warp()
        import anny  # imported here: the first build takes ~80 s and caches to disk

        self.device = torch.device(device)
        self._model = anny.Anny().to(dtype=torch.float32, device=self.device)
        self._model.eval()
        self._faces = self._model.get_triangular_faces().to(torch.int64).cpu()
        self._bones = list(self._model.bone_labels)
        self._shape_names = list(self._model.phenotype_labels)
        idx = self._model.vertex_bone_indices.cpu().long()
        w = self._model.vertex_bone_weights.cpu().float()
        dense = torch.zeros(idx.shape[0], len(self._bones))
        dense.scatter_add_(1, idx, w)
        self._weights = dense / dense.sum(1, keepdim=True).clamp_min(1e-12)

    @property
    def shape_names(self) -> list[str]:
        return self._shape_names

    @property
    def bone_parents(self) -> list[int]:
        return [int(p) for p in self._model.bone_parents]

    def default_shape(self) -> np.ndarray:
        return np.full(len(self._shape_names), 0.5, dtype=np.float32)

    def _shape_tensor(self, shape, batch: int) -> torch.Tensor:
        s = self.default_shape() if shape is None else shape
        s = torch.as_tensor(np.asarray(s, dtype=np.float32) if not torch.is_tensor(s) else s, dtype=torch.float32)
        if s.shape != (len(self._shape_names),):
            raise SkinfreeError(
                f"anny shape must have {len(self._shape_names)} values {self._shape_names}, got {tuple(s.shape)}"
            )
        if not torch.isfinite(s).all():
            raise SkinfreeError("body shape holds non-finite values")
        return s.to(self.device).expand(batch, -1)

    def forward(self, poses, root_translation=None, shape=None) -> BodyOutput:
        poses = torch.as_tensor(poses, dtype=torch.float32, device=self.device)
        if poses.ndim != 3 or poses.shape[1:] != (len(self._bones), 3):
            raise SkinfreeError(
                f"anny poses must be (T, {len(self._bones)}, 3) axis-angle, got {tuple(poses.shape)}"
            )
        t = poses.shape[0]
        mats = torch.eye(4, device=self.device).repeat(t, len(self._bones), 1, 1)
        mats[:, :, :3, :3] = roma.rotvec_to_rotmat(poses)
        if root_translation is not None:
            tr = torch.as_tensor(root_translation, dtype=torch.float32, device=self.device)
            if tr.shape != (t, 3):
                raise SkinfreeError(f"root_translation must be ({t}, 3), got {tuple(tr.shape)}")
            mats[:, 0, :3, 3] = tr
        phen = self._shape_tensor(shape, t)
        with torch.no_grad():
            out = self._model(pose_parameters=mats, phenotype_kwargs=phen)
        bones = out["bone_poses"].float()
        return BodyOutput(
            vertices=out["vertices"].float(),
            bone_transforms=bones,
            root_transform=bones[:, 0].clone(),
        )


@functools.lru_cache(maxsize=2)
def _cached(device: str) -> AnnyBody:
    return AnnyBody(device)


def get_body(name: str = "anny", device: str = "cpu") -> BodyModel:
    """The body model called ``name``: ``"anny"`` (ships with skinfree), or ``smpl:PATH``, ``smplh:PATH``,
    ``smplx:PATH`` for the user's own SMPL-family model files (see :mod:`skinfree.body.smpl_body`).
    One instance per model and process."""
    if name == "anny":
        return _cached(str(device))

    if is_smpl_spec(name):
        return get_smpl_body(name, str(device))
    raise SkinfreeError(f"unknown body model {name!r} (available: anny, smpl:PATH, smplh:PATH, smplx:PATH)")
