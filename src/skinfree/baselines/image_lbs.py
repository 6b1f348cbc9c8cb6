"""The paper's skinning ablations (Table "Effects of the skin-free approach"): image transfer mixed with LBS.

Both use nearest-body-vertex skinning weights (:class:`~skinfree.baselines.lbs.SkinnedGarment`) and the
image-transfer networks, trainer and fusion unchanged:

- ``it_lbs`` (IT + LBS): the networks map the template images (and the posed-body images) to images of
  the garment in the *canonical* space — the simulated garment unposed by inverse LBS, rendered through
  the template raster. Prediction fuses those canonical images into canonical vertices (collision against
  the rest body) and poses them by LBS.
- ``lbs_it`` (LBS + IT): the networks refine images of the LBS-posed template (rendered through the same
  raster, in the normalised body frame) into the posed-garment images, as DeepWrinkles-style methods do;
  prediction fuses them like our method.

Each also comes on our base (``it_lbs_base``, ``lbs_it_base``): the networks, their kernel ridge base and
training over cross-fitted bases are ours, so the rows differ from ours only by the skinning. IT + LBS's base
is not anchored to the posed body (its targets are unposed); LBS + IT's networks read the skinned template
where ours read the template.
"""

from __future__ import annotations

import numpy as np
import torch

from skinfree.baselines.image_base import ImageBaseline, render_pair
from skinfree.baselines.lbs import SkinnedGarment
from skinfree.data.dataset import GarmentDataset
from skinfree.geometry.frames import from_body_frame, to_body_frame
from skinfree.geometry.mesh import vertex_normals


class _SkinnedImageBaseline(ImageBaseline):
    def _prepare(self, dataset: GarmentDataset, template: str) -> None:
        w = self.buffers["weights"].numpy() if "weights" in self.buffers else None
        self.skin = SkinnedGarment(self.body, self.template, w)
        self._attrs: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
        self.faces = torch.from_numpy(self.template.faces)

    def _extra_buffers(self) -> dict[str, torch.Tensor]:
        return {"weights": self.skin.weights}

    def _override(self, cid: str) -> tuple[torch.Tensor, torch.Tensor]:
        """(T, N, 3) positions and normals (normalised frame) that replace one image pair of each frame."""
        if cid not in self._attrs:
            c = self._clips[cid]
            p = self._frames_geometry(c.body, c.body_shape, torch.from_numpy(c.garment))
            self._attrs[cid] = (p, vertex_normals(p, self.faces))
        return self._attrs[cid]

    def _frames_geometry(self, bo, shape, garment) -> torch.Tensor:
        raise NotImplementedError

    def _render(self, p: torch.Tensor, n: torch.Tensor | None = None):
        return render_pair(self.cache.garment_renderer(self.template.name), p, n, self.faces, self.enc)


class ITLBSBaseline(_SkinnedImageBaseline):
    """IT + LBS: transfer to canonical-space images (targets by inverse LBS), then skin the fused mesh."""

    name = "it_lbs"

    def _frames_geometry(self, bo, shape, garment) -> torch.Tensor:
        t = self.skin.transforms(bo.bone_transforms, shape)
        canon = self.skin.unpose(garment, t)  # canonical (zero-pose) world frame
        return to_body_frame(canon, self.skin.canon.rest(shape).root_transform.expand(len(canon), -1, -1))

    def _item(self, cid: str, k: int) -> dict:
        item = dict(self.cache.frame_images(cid, k))
        p, n = self._override(cid)
        pos, nrm = self._render(p[k:k + 1], n[k:k + 1])
        item["target_pos"], item["target_nrm"] = pos[0], nrm[0]
        return item

    def _predict_frames(self, bo, shape: np.ndarray, history: torch.Tensor | None = None) -> np.ndarray:
        name = self.template.name
        bimg = self.cache.render_body_images(bo.vertices, bo.root_transform, name, shape)
        timg = self.cache.template_images(name)
        img = self.transfer({"pos": timg["template_pos"], "nrm": timg["template_nrm"]},
                            {"pos": bimg["body_pos"], "nrm": bimg["body_nrm"]}, history)
        rest = self.skin.canon.rest(shape)
        b = len(bo.vertices)
        root0 = rest.root_transform.expand(b, -1, -1)
        body_bf = to_body_frame(rest.vertices.expand(b, -1, -1), root0)
        canon = from_body_frame(self.fuse(img, body_bf), root0)
        return self.skin.pose(canon, self.skin.transforms(bo.bone_transforms, shape)).numpy()


class LBSITBaseline(_SkinnedImageBaseline):
    """LBS + IT: refine images of the LBS-posed template into the posed-garment images, then fuse."""

    name = "lbs_it"

    def _frames_geometry(self, bo, shape, garment=None) -> torch.Tensor:
        t = self.skin.transforms(bo.bone_transforms, shape)
        posed = self.skin.pose(self.skin.canonical_template(shape), t)
        return to_body_frame(posed, bo.root_transform)

    def _item(self, cid: str, k: int) -> dict:
        item = dict(self.cache.frame_images(cid, k))
        p, n = self._override(cid)
        pos, nrm = self._render(p[k:k + 1], n[k:k + 1])
        item["template_pos"], item["template_nrm"] = pos[0], nrm[0]
        # a name per frame keeps the trainer from sharing one garment encoding between them; a ridge base is
        # per garment name, and the trainer then finds the images differ and shares nothing either
        if self.base == "template":
            item["template"] = f"{self.template.name}@{cid}#{k}"
        return item

    def _predict_frames(self, bo, shape: np.ndarray, history: torch.Tensor | None = None) -> np.ndarray:
        name = self.template.name
        bimg = self.cache.render_body_images(bo.vertices, bo.root_transform, name, shape)
        p = self._frames_geometry(bo, shape)
        pos, nrm = self._render(p)
        img = self.transfer({"pos": pos, "nrm": nrm}, {"pos": bimg["body_pos"], "nrm": bimg["body_nrm"]}, history)
        v = self.fuse(img, to_body_frame(bo.vertices, bo.root_transform))
        return from_body_frame(v, bo.root_transform).numpy()


class ITLBSOurBase(ITLBSBaseline):
    """IT + LBS over our networks and kernel ridge base (not anchored: the canonical garment does not follow the
    posed body)."""

    name = "it_lbs_base"
    base = "ridge"
    anchor = False


class LBSITOurBase(LBSITBaseline):
    """LBS + IT over our networks and anchored kernel ridge base, the networks reading the skinned template."""

    name = "lbs_it_base"
    base = "ridge"
