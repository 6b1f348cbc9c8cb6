"""A small synthetic stand-in for ``FrameImageDataset`` (tests and benchmarks).

Each frame's target is a learnable function of its template and body images: the body images are
smooth fields driven by a random per-frame "pose", and the garment follows the body inside its
template silhouette, with a per-garment offset. Items follow the frame-image dict contract:
``template_pos``, ``template_nrm``, ``body_pos``, ``body_nrm``, ``target_pos``, ``target_nrm`` each
(V, 3, H, W) float32 in [0, 1], ``mask`` and ``body_mask`` (V, 1, H, W), ``template`` (str),
``clip_id`` (str), ``frame`` (int), and ``body_pos_history`` (L, V, 3, H, W), the body of earlier frames of
the same clip (as :class:`~skinfree.render.image_dataset.FrameImageDataset` gives for ``model.base_history``).
"""

from __future__ import annotations

import math

import torch
from torch.utils.data import Dataset


class SyntheticFrames(Dataset):
    """``frames_per_clip * clips`` frames spread over ``templates`` garments (one body shape each).

    Args:
        num_frames: number of items.
        image_size: H = W in pixels.
        templates: garment names; frame i uses ``templates[i % len(templates)]``.
        views: V.
        seed: selects the frames (a different seed gives different poses, same garments).
        clips: number of clip ids the frames are spread over.
        history: lags, in frames of a clip, of the earlier bodies each item holds (the CPU config's
            ``model.base_history`` by default; the clip's first frame where there are fewer).
    """

    def __init__(self, num_frames: int = 32, image_size: int = 32, templates: tuple[str, ...] = ("shirt",),
                 views: int = 2, seed: int = 0, clips: int = 4, history: tuple[int, ...] = (3, 9)) -> None:
        self.n = num_frames
        self.history = tuple(history)
        # items i and i + step share garment and clip: consecutive frames of one clip are that far apart
        self._step = math.lcm(len(templates), clips)
        self.s = image_size
        self.templates = tuple(templates)
        self.views = views
        self.seed = seed
        self.clips = clips
        yy, xx = torch.meshgrid(torch.linspace(-1, 1, image_size), torch.linspace(-1, 1, image_size),
                                indexing="ij")
        self._xx, self._yy = xx, yy
        self._garments = {name: self._garment(k) for k, name in enumerate(self.templates)}

    def _garment(self, k: int) -> dict[str, torch.Tensor]:
        xx, yy = self._xx, self._yy
        masks, pos, nrm = [], [], []
        for v in range(self.views):
            # Garment k is an ellipse of its own size; the back view is mirrored.
            x = -xx if v % 2 else xx
            rx, ry = 0.55 + 0.15 * k, 0.7 - 0.1 * k
            m = ((x / rx) ** 2 + (yy / ry) ** 2 <= 1.0).float()
            masks.append(m[None])
            pos.append(torch.stack([0.5 + 0.4 * x, 0.5 + 0.4 * yy, 0.5 + 0.2 * (1 - x ** 2)]) * m)
            nrm.append(torch.stack([0.5 + 0.3 * x, 0.5 + 0.1 * yy, 0.8 - 0.2 * x ** 2]) * m)
        return {"mask": torch.stack(masks), "pos": torch.stack(pos), "nrm": torch.stack(nrm),
                "offset": torch.tensor([0.03, -0.02, 0.01]).view(1, 3, 1, 1) * (1 + k)}

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict:
        if not 0 <= i < self.n:
            raise IndexError(i)
        name = self.templates[i % len(self.templates)]
        gar = self._garments[name]
        out: dict = {"template": name, "clip_id": f"{name}__synthetic__{i % self.clips}", "frame": i}
        body_mask = (self._xx.abs() <= 0.8).float()[None].expand(self.views, 1, self.s, self.s).clone()
        for mod, phase in (("pos", 0.0), ("nrm", 1.0)):
            body = self._body(i, phase) * body_mask
            tmpl = gar[mod]
            # The garment follows the body inside its silhouette, plus a garment-specific offset.
            tgt = (tmpl + 0.6 * (body - 0.5 * body_mask) + gar["offset"]) * gar["mask"]
            out[f"template_{mod}"] = tmpl.clone()
            out[f"body_{mod}"] = body.clamp(0, 1)
            out[f"target_{mod}"] = tgt.clamp(0, 1)
        if self.history:
            out["body_pos_history"] = torch.stack([
                (self._body(max(i - lag * self._step, i % self._step), 0.0) * body_mask).clamp(0, 1)
                for lag in self.history])
        out["mask"] = gar["mask"].clone()
        out["body_mask"] = body_mask
        return out

    def _body(self, i: int, phase: float) -> torch.Tensor:
        """(V, 3, H, W) item ``i``'s body image field (before the body mask)."""
        g = torch.Generator().manual_seed(self.seed * 100_003 + i)
        theta = torch.rand(4, generator=g) * 2 - 1
        xx, yy = self._xx, self._yy
        views = []
        for v in range(self.views):
            x = -xx if v % 2 else xx
            wave = torch.sin(3 * x + math.pi * theta[0] + phase) * torch.cos(2 * yy + math.pi * theta[1])
            views.append(torch.stack([0.5 + 0.3 * x + 0.15 * theta[2] * wave,
                                      0.5 + 0.3 * yy + 0.15 * theta[3] * wave,
                                      0.5 + 0.2 * wave]))
        return torch.stack(views)
