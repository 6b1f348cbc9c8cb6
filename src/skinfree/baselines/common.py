"""What the baselines' implementations share: training clips, small networks, the Adam loop, save/load plumbing.

The folder format is :mod:`skinfree.baselines.store`; names and entry points are :mod:`skinfree.baselines.registry`.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar

import numpy as np
import torch
from torch import nn

from skinfree.baselines.store import (config_digest, is_trained, load_train_state, read_baseline, resolve_config,
                                     save_baseline, save_train_state)
from skinfree.body.base import BodyModel, BodyOutput
from skinfree.config import config_from_dict, config_to_dict
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.garments.template import GarmentTemplate

# --------------------------------------------------------------------------------------------- data
@dataclass
class PreparedClip:
    """One clip with its posed body, ready for a baseline.

    Attributes:
        clip_id: the dataset's clip id.
        poses: (T, J, 3) float32 axis-angle pose parameters.
        root_translation: (T, 3) float32 metres.
        body_shape: (S,) float32.
        garment: (T, N, 3) float32 simulated garment, world frame, metres.
        body: the posed body (vertices, bone transforms, root transform).
    """

    clip_id: str
    poses: np.ndarray
    root_translation: np.ndarray
    body_shape: np.ndarray
    garment: np.ndarray
    body: BodyOutput


def prepare_clips(dataset: GarmentDataset, template: str, split: str | None = "train",
                  max_clips: int | None = None) -> list[PreparedClip]:
    """Load the finished clips of ``template`` in ``split`` and pose their bodies.

    Raises:
        SkinfreeError: the template is unknown or has no finished clip in that split.
    """
    tpl = dataset.template(template)
    ids = dataset.clip_ids(split=split, template=template)
    if max_clips is not None:
        ids = ids[:max_clips]
    if not ids:
        raise SkinfreeError(f"dataset {dataset.root} has no finished {split or ''} clip of template {template!r}")
    out = []
    for cid in ids:
        c = dataset.load_clip(cid)
        if c.garment_vertices.shape[1] != tpl.num_vertices:
            raise SkinfreeError(f"clip {cid!r} has {c.garment_vertices.shape[1]} garment vertices, "
                                f"template {template!r} has {tpl.num_vertices}")
        out.append(PreparedClip(cid, c.motion.poses.astype(np.float32), c.motion.root_translation.astype(np.float32),
                                c.body_shape, c.garment_vertices, dataset.pose_body(c)))
    return out


def check_motion(body: BodyModel, poses, root_translation, body_shape) -> tuple[torch.Tensor, torch.Tensor, np.ndarray]:
    """Validate a motion for ``predict``; returns float32 tensors (T, J, 3), (T, 3) and the shape (S,)."""
    p = torch.as_tensor(np.asarray(poses, np.float32))
    j = len(body.bone_names)
    if p.ndim != 3 or p.shape[1:] != (j, 3) or p.shape[0] == 0:
        raise SkinfreeError(f"poses must be (T, {j}, 3) axis-angle, got {tuple(p.shape)}")
    tr = torch.as_tensor(np.asarray(root_translation, np.float32))
    if tr.shape != (p.shape[0], 3):
        raise SkinfreeError(f"root_translation must be ({p.shape[0]}, 3), got {tuple(tr.shape)}")
    s = np.asarray(body_shape, np.float32)
    if s.shape != (len(body.shape_names),):
        raise SkinfreeError(f"body_shape must have {len(body.shape_names)} values, got shape {s.shape}")
    if not (torch.isfinite(p).all() and torch.isfinite(tr).all() and np.isfinite(s).all()):
        raise SkinfreeError("the motion holds non-finite values")
    return p, tr, s


def template_shape(template: GarmentTemplate, body: BodyModel) -> np.ndarray:
    """(S,) the body shape a template was fitted to (the body's average shape if it does not say)."""
    return template.body_shape if template.body_shape is not None else body.default_shape()


def template_buffers(tpl: GarmentTemplate) -> dict[str, torch.Tensor]:
    """The template as tensors (stored in a checkpoint so that predicting needs no dataset)."""
    bufs = {
        "tpl_vertices": torch.from_numpy(tpl.vertices),
        "tpl_faces": torch.from_numpy(tpl.faces),
        "tpl_pins": torch.from_numpy(tpl.pins),
        "tpl_pin_body": torch.from_numpy(tpl.pin_body_vertices),
    }
    if tpl.body_shape is not None:
        bufs["tpl_body_shape"] = torch.from_numpy(tpl.body_shape)
    return bufs


def template_from_buffers(bufs: dict[str, torch.Tensor], meta: dict) -> GarmentTemplate:
    """Rebuild the template stored by :func:`template_buffers` (+ :func:`template_meta`)."""
    return GarmentTemplate(
        meta["template"], meta["garment_type"], bufs["tpl_vertices"].numpy(), bufs["tpl_faces"].numpy(),
        bufs["tpl_pins"].numpy(), bufs["tpl_pin_body"].numpy(), bool(meta.get("loose", False)),
        bufs["tpl_body_shape"].numpy() if "tpl_body_shape" in bufs else None,
    )


def template_meta(tpl: GarmentTemplate) -> dict:
    """The template's name, type and looseness (JSON), stored beside :func:`template_buffers`."""
    return {"template": tpl.name, "garment_type": tpl.garment_type, "loose": bool(tpl.loose)}


def shapes_vary(clips: list[PreparedClip]) -> bool:
    """True if the clips hold more than one body shape (then the regressors take the shape as input)."""
    return len({c.body_shape.tobytes() for c in clips}) > 1


# --------------------------------------------------------------------------------------------- networks
@dataclass
class RegressorConfig:
    """Network and Adam settings shared by the pose regressors (``lbs``, ``mlp3d``, ``gcn3d``).

    Attributes:
        hidden, layers: network width and depth (each regressor's config says of what).
        steps, batch_size, lr, weight_decay: Adam settings (warm-up + cosine decay, :func:`train_adam`).
        use_shape: feed the body shape to the network; None = only if the training clips hold several shapes.
        seed: initialisation and batch order.
    """

    _label: ClassVar[str] = "regressor config"  # names the config in validate's message
    hidden: int = 256
    layers: int = 2
    steps: int = 1000
    batch_size: int = 32
    lr: float = 1e-3
    weight_decay: float = 0.0
    use_shape: bool | None = None
    seed: int = 0

    def validate(self) -> None:
        """Raise :class:`SkinfreeError` for settings no network can be trained with."""
        if self.hidden < 1 or self.layers < 0 or self.steps < 0 or self.batch_size < 1 or self.lr <= 0:
            raise SkinfreeError(f"{self._label}: hidden, batch_size >= 1, layers, steps >= 0 and lr > 0 are required")


class MLP(nn.Module):
    """Plain MLP ``in -> hidden x layers -> out`` with SiLU; the last layer starts at zero (predicts 0)."""

    def __init__(self, d_in: int, d_out: int, hidden: int = 256, layers: int = 2) -> None:
        super().__init__()
        mods: list[nn.Module] = []
        d = d_in
        for _ in range(layers):
            mods += [nn.Linear(d, hidden), nn.SiLU()]
            d = hidden
        last = nn.Linear(d, d_out)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        mods.append(last)
        self.net = nn.Sequential(*mods)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net(x)


class Standardizer(nn.Module):
    """``(x - mean) / std`` with statistics fixed at fit time (stored as buffers in the checkpoint)."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, x: torch.Tensor, min_std: float = 1e-2) -> "Standardizer":
        self.mean.copy_(x.mean(0))
        self.std.copy_(x.std(0).clamp_min(min_std) if len(x) > 1 else torch.ones_like(self.std))
        return self

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return (x - self.mean) / self.std


def train_adam(net: nn.Module, loss_fn: Callable[[torch.Generator], torch.Tensor], *, steps: int, lr: float,
               out_dir: Path, digest: str, weight_decay: float = 0.0, min_lr_ratio: float = 0.05,
               warmup: int = 50, seed: int = 0, ckpt_every: int = 250, progress: bool = True,
               desc: str = "train") -> list[float]:
    """Adam with warm-up + cosine decay, resumable from ``out_dir/.train_state.*``.

    ``loss_fn(gen)`` draws its own mini-batch with ``gen``, seeded per step from ``seed``, so a resumed run
    draws the same batches. Returns the per-step losses (also those of the part before a resume).
    """
    from tqdm.auto import tqdm

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    opt = torch.optim.Adam(net.parameters(), lr=lr, weight_decay=weight_decay)
    start, losses = load_train_state(out_dir, net, opt, digest)

    def lr_at(s: int) -> float:
        if s < warmup:
            return lr * (s + 1) / warmup
        f = (s - warmup) / max(1, steps - warmup)
        return lr * (min_lr_ratio + (1 - min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * min(f, 1.0))))

    bar = tqdm(total=steps, initial=start, desc=desc, disable=not progress, leave=False, dynamic_ncols=True)
    net.train()
    gen = torch.Generator()
    for s in range(start, steps):
        for g in opt.param_groups:
            g["lr"] = lr_at(s)
        gen.manual_seed(seed * 1_000_003 + s)
        loss = loss_fn(gen)
        if not torch.isfinite(loss):
            raise SkinfreeError(f"{desc}: the loss became non-finite at step {s} (try a lower learning rate)")
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
        if (s + 1) % 20 == 0:
            bar.set_postfix(loss=f"{np.mean(losses[-20:]):.3g}")
        bar.update(1)
        if ckpt_every and (s + 1) % ckpt_every == 0 and s + 1 < steps:
            save_train_state(out_dir, net, opt, s + 1, digest, losses)
    bar.close()
    net.eval()
    return losses



class TorchBaseline:
    """Shared plumbing of the baselines here: config, metadata, buffers, a network, save/load."""

    name: ClassVar[str] = ""
    config_class: ClassVar[type] = object
    default_out: ClassVar[str] = "baseline"

    def __init__(self) -> None:
        self.config: Any = None
        self.meta: dict = {}
        self.buffers: dict[str, torch.Tensor] = {}
        self.net: nn.Module | None = None

    def fit(self, dataset: GarmentDataset, template: str, config: Any = None,
            out_dir: str | os.PathLike | None = None, progress: bool = True) -> None:
        """Train on the train split of ``template`` and save to ``out_dir`` (default: :attr:`default_out`; a
        no-op if already trained there with the same settings and data)."""
        out_dir = Path(out_dir or self.default_out)
        plan = self._fit_plan(dataset, template, config, out_dir)
        if plan is None:
            return
        cfg, clips, digest = plan
        torch.manual_seed(cfg.seed)
        self._train(dataset, template, cfg, clips, digest, out_dir, progress)

    def _train(self, dataset: GarmentDataset, template: str, cfg: Any, clips: list[PreparedClip], digest: str,
               out_dir: Path, progress: bool) -> None:
        """Fit on ``clips`` with settings ``cfg`` and save to ``out_dir`` (``digest`` marks the result)."""
        raise NotImplementedError

    def _fit_plan(self, dataset: GarmentDataset, template: str, config: Any, out_dir: Path
                  ) -> tuple[Any, list[PreparedClip], str] | None:
        """The settings, train clips and digest of fitting ``template``; None when ``out_dir`` already holds
        this very training (then this object becomes the baseline loaded from there)."""
        cfg = resolve_config(self.config_class, config)
        clips = prepare_clips(dataset, template, "train")
        digest = config_digest({"name": self.name, "config": config_to_dict(cfg), "template": template,
                                "clips": [c.clip_id for c in clips],
                                "plan": dataset.manifest.get("plan_digest"), "root": str(dataset.root.resolve())})
        if is_trained(out_dir, self.name, digest):
            self.__dict__.update(type(self).load(out_dir).__dict__)
            return None
        return cfg, clips, digest

    # subclasses: build self.net from (config, meta, buffers) without training
    def _build(self) -> None:
        raise NotImplementedError

    @property
    def trained(self) -> bool:
        return bool(self.meta)

    def _require_trained(self) -> None:
        if not self.trained:
            raise SkinfreeError(f"baseline {self.name!r} is not trained (call fit or load)")

    def save(self, directory: str | os.PathLike) -> None:
        """Write this trained baseline to ``directory`` (see the module docstring)."""
        self._require_trained()
        save_baseline(directory, self.name, self.config, self.meta, self.net, self.buffers)

    @classmethod
    def _read_saved(cls, directory: str | os.PathLike) -> tuple["TorchBaseline", dict | None]:
        """A new instance with the config, meta and buffers saved in ``directory``, and the saved weights."""
        info, net_state, bufs = read_baseline(directory)
        if info["name"] != cls.name:
            raise SkinfreeError(f"{directory} holds baseline {info['name']!r}, not {cls.name!r}")
        obj = cls()
        obj.config = config_from_dict(cls.config_class, info["config"])
        obj.meta, obj.buffers = info["meta"], bufs
        return obj, net_state

    @classmethod
    def load(cls, directory: str | os.PathLike):
        """Read a baseline saved by :meth:`save`."""
        obj, net_state = cls._read_saved(directory)
        obj._build()
        if obj.net is not None:
            try:
                obj.net.load_state_dict(net_state)
            except RuntimeError as e:
                raise SkinfreeError(f"{directory}: weights do not match the {cls.name} network ({e})") from None
            obj.net.eval()
        return obj
