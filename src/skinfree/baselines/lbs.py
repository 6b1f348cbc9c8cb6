"""LBS + learned canonical displacements (the TailorNet / Santesteban family).

The garment takes the skinning weights of its nearest rest body vertex and follows the body's bones by
linear blend skinning (:mod:`skinfree.body.skinning`). An MLP maps the pose (rotation-6D of the bones
that move the garment, plus the body shape when the training data holds several) to per-vertex
displacements in the canonical (zero-pose) space, added before skinning:

    ``x(t) = LBS(template + MLP(pose(t)), W, T(t))``.

Training targets are the simulated garments. ``loss_space="canonical"`` (default) regresses the canonical
displacements obtained by inverse LBS of the simulation (TailorNet); ``"posed"`` compares the skinned
prediction with the simulation in world space (Santesteban et al.), which is not thrown off where inverse
LBS is ill-conditioned (blends of opposite rotations). On the demo dataset both gave the same test RMSE
(1.96 vs 1.97 mm); the canonical loss trains about 2x faster.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar, Literal

import numpy as np
import torch
from torch import nn

from skinfree.baselines.common import (MLP, PreparedClip, RegressorConfig, Standardizer, TorchBaseline, check_motion,
                                       shapes_vary, template_buffers, template_from_buffers, template_meta,
                                       template_shape, train_adam)
from skinfree.baselines.store import clear_train_state
from skinfree.body import get_body
from skinfree.body.skinning import (blend_transforms, garment_bones, inverse_lbs, lbs, nearest_skinning_weights,
                                    pose_features, skinning_transforms)
from skinfree.data.dataset import GarmentDataset
from skinfree.garments.fitting import CanonicalBody


@dataclass
class LBSConfig(RegressorConfig):
    """Settings of the LBS + displacement baseline (defaults train in well under a minute on 2 CPU cores).

    Attributes:
        displacement: learn the canonical displacement regressor (False: plain LBS of the template).
        loss_space: ``"posed"`` (world-space vertex error after skinning) or ``"canonical"``.
        The network and Adam settings are :class:`RegressorConfig`'s (``hidden``, ``layers``: the MLP's width
        and number of hidden layers), with 1500 steps.
    """

    _label: ClassVar[str] = "lbs config"
    steps: int = 1500
    displacement: bool = True
    loss_space: Literal["posed", "canonical"] = "canonical"


class PoseRegressor(nn.Module):
    """Standardised motion features -> MLP -> outputs scaled by a fixed ``scale`` (so the MLP sees O(1))."""

    def __init__(self, d_in: int, d_out: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.inputs = Standardizer(d_in)
        self.mlp = MLP(d_in, d_out, hidden, layers)
        self.register_buffer("scale", torch.ones(()))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.mlp(self.inputs(x)) * self.scale


def motion_features(poses, bones: np.ndarray, body_shape: np.ndarray | None) -> torch.Tensor:
    """(T, D) features: rotation-6D of ``bones`` (+ the body shape repeated per frame if given)."""
    f = pose_features(poses, bones)
    if body_shape is not None:
        s = torch.as_tensor(np.asarray(body_shape, np.float32)).expand(f.shape[0], -1)
        f = torch.cat([f, s], 1)
    return f


class SkinnedGarment:
    """Nearest-body-vertex skinning of one template (weights, bones, canonical bodies) for fitting and predicting."""

    def __init__(self, body, template, weights: np.ndarray | None = None) -> None:
        self.body = body
        self.template = template
        self.canon = CanonicalBody(body, template)
        if weights is None:
            rest = self.canon.rest(template_shape(template, body)).vertices[0].numpy()
            weights = nearest_skinning_weights(template.vertices, rest, body.skinning_weights)
        self.weights = torch.as_tensor(weights, dtype=torch.float32)
        parents = getattr(body, "bone_parents", None)
        self.bones = garment_bones(self.weights.numpy(), parents)

    def transforms(self, bone_transforms: torch.Tensor, shape: np.ndarray) -> torch.Tensor:
        """(T, J, 4, 4) skinning transforms of a posed body of ``shape``."""
        return skinning_transforms(bone_transforms, self.canon.rest(shape).bone_transforms[0])

    def canonical_template(self, shape: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.asarray(self.canon.template_vertices(shape), np.float32))

    def pose(self, canonical: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
        return lbs(canonical, self.weights, transforms)

    def unpose(self, posed: torch.Tensor, transforms: torch.Tensor) -> torch.Tensor:
        return inverse_lbs(posed, self.weights, transforms)


@dataclass
class _Data:
    x: torch.Tensor  # (F, D) features
    canon0: torch.Tensor  # (F, N, 3) canonical template of each frame's shape
    disp: torch.Tensor | None  # (F, N, 3) canonical displacement targets (inverse LBS; canonical loss only)
    blend: torch.Tensor  # (F, N, 3, 4) blended skinning transforms
    posed: torch.Tensor  # (F, N, 3) simulated garment


def _gather(sk: SkinnedGarment, clips: list[PreparedClip], use_shape: bool, canonical: bool) -> _Data:
    """Training arrays; the inverse-LBS targets only for the canonical loss (the posed one never unposes)."""
    xs, c0s, ds, ms, ps = [], [], [], [], []
    for c in clips:
        t = sk.transforms(c.body.bone_transforms, c.body_shape)
        c0 = sk.canonical_template(c.body_shape)
        g = torch.from_numpy(c.garment)
        xs.append(motion_features(c.poses, sk.bones, c.body_shape if use_shape else None))
        c0s.append(c0.expand(len(g), -1, -1))
        if canonical:
            ds.append(sk.unpose(g, t) - c0)
        ms.append(blend_transforms(sk.weights, t))
        ps.append(g)
    disp = torch.cat(ds) if canonical else None
    return _Data(torch.cat(xs), torch.cat(c0s), disp, torch.cat(ms), torch.cat(ps))


class LBSBaseline(TorchBaseline):
    """LBS with nearest-body-vertex weights + an MLP for pose-dependent canonical displacements."""

    name = "lbs"
    config_class = LBSConfig

    def _build(self) -> None:
        self.template = template_from_buffers(self.buffers, self.meta)
        self.body = get_body(self.meta["body"])
        self.skin = SkinnedGarment(self.body, self.template, self.buffers["weights"].numpy())
        n = self.template.num_vertices
        self.net = (PoseRegressor(int(self.meta["num_features"]), 3 * n, self.config.hidden, self.config.layers)
                    if self.config.displacement else None)

    default_out = "baseline_lbs"

    def _train(self, dataset: GarmentDataset, template: str, cfg: LBSConfig, clips: list[PreparedClip],
               digest: str, out_dir: Path, progress: bool) -> None:
        body = dataset.body()
        tpl = dataset.template(template)
        sk = SkinnedGarment(body, tpl)
        use_shape = shapes_vary(clips) if cfg.use_shape is None else cfg.use_shape
        data = _gather(sk, clips, use_shape, cfg.displacement and cfg.loss_space == "canonical")
        n = tpl.num_vertices
        self.config = cfg
        self.meta = {**template_meta(tpl), "body": body.name, "digest": digest, "use_shape": bool(use_shape),
                     "num_features": int(data.x.shape[1]), "bones": [body.bone_names[b] for b in sk.bones],
                     "train_clips": [c.clip_id for c in clips]}
        self.buffers = {**template_buffers(tpl), "weights": sk.weights}
        self.body, self.template, self.skin = body, tpl, sk
        self.net = None
        if cfg.displacement:
            net = PoseRegressor(data.x.shape[1], 3 * n, cfg.hidden, cfg.layers)
            net.inputs.fit(data.x)
            sigma = float(data.disp.std()) if cfg.loss_space == "canonical" else float(
                (data.posed - _skin(data.blend, data.canon0)).std())
            net.scale.fill_(max(sigma, 1e-4))
            f = len(data.x)

            def loss_fn(gen: torch.Generator) -> torch.Tensor:
                i = torch.randint(0, f, (min(cfg.batch_size, f),), generator=gen)
                d = net(data.x[i]).view(len(i), n, 3)
                if cfg.loss_space == "canonical":
                    err = d - data.disp[i]
                else:
                    err = _skin(data.blend[i], data.canon0[i] + d) - data.posed[i]
                return (err ** 2).sum(-1).mean() / net.scale ** 2

            losses = train_adam(net, loss_fn, steps=cfg.steps, lr=cfg.lr, weight_decay=cfg.weight_decay,
                                out_dir=out_dir, digest=digest, seed=cfg.seed, progress=progress, desc="lbs")
            self.net = net
            self.meta["loss_start"] = float(np.mean(losses[:10])) if losses else None
            self.meta["final_loss"] = float(np.mean(losses[-50:])) if losses else None
        with torch.no_grad():
            pred = self._posed(data.x, data.canon0, data.blend)
        self.meta["train_rmse_mm"] = float(((pred - data.posed) ** 2).sum(-1).mean().sqrt()) * 1000
        self.save(out_dir)
        clear_train_state(out_dir)

    def _posed(self, x: torch.Tensor, canon0: torch.Tensor, blend: torch.Tensor) -> torch.Tensor:
        if self.net is None:
            return _skin(blend, canon0)
        d = self.net(x).view(len(x), -1, 3)
        return _skin(blend, canon0 + d)

    @torch.no_grad()
    def canonical(self, poses, body_shape) -> torch.Tensor:
        """(T, N, 3) predicted canonical (zero-pose) garment: template + displacement."""
        shape = np.asarray(body_shape, np.float32)
        c0 = self.skin.canonical_template(shape)
        t = len(poses)
        if self.net is None:
            return c0.expand(t, -1, -1).clone()
        x = motion_features(poses, self.skin.bones, shape if self.meta["use_shape"] else None)
        return c0 + self.net(x).view(t, -1, 3)

    @torch.no_grad()
    def predict(self, poses, root_translation, body_shape) -> np.ndarray:
        """(T, N, 3) float32 world-frame garment vertices, metres, for a motion (see :class:`Baseline`)."""
        self._require_trained()
        p, tr, s = check_motion(self.body, poses, root_translation, body_shape)
        bo = self.body.forward(p, tr, s)
        t = self.skin.transforms(bo.bone_transforms, s)
        return self.skin.pose(self.canonical(p, s), t).numpy().astype(np.float32)


def _skin(blend: torch.Tensor, canonical: torch.Tensor) -> torch.Tensor:
    """Apply blended (…, N, 3, 4) transforms to canonical points (…, N, 3)."""
    return torch.einsum("...nij,...nj->...ni", blend[..., :3], canonical) + blend[..., 3]
