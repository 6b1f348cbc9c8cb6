"""What every baseline shares: the interface, the registry, training data, checkpoints and the Adam loop.

A trained baseline is a folder::

    OUT/baseline.json          name, config, metadata (written last: its presence means "trained")
    OUT/model.safetensors      network weights (``net.*``) and fixed arrays (``buf.*``: template, weights...)
    OUT/.train_state.*         optimiser state while training (resumed after a kill, removed when done)
"""

from __future__ import annotations

import dataclasses
import hashlib
import importlib
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, ClassVar, Protocol, runtime_checkable

import numpy as np
import torch
from torch import nn

from skinfree.body.base import BodyModel, BodyOutput
from skinfree.config import config_from_dict, config_to_dict
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.garments.template import GarmentTemplate
from skinfree.io import atomic_path, atomic_write_json, read_json

FORMAT = "skinfree-baseline"
VERSION = 1
_JSON = "baseline.json"
_WEIGHTS = "model.safetensors"
_STATE = ".train_state.safetensors"
_STATE_JSON = ".train_state.json"


@runtime_checkable
class Baseline(Protocol):
    """A garment-animation method the paper compares against.

    ``fit`` trains on the train-split clips of one template and checkpoints into ``out_dir``;
    ``predict`` maps a body motion to world-frame garment vertices in metres.
    """

    name: str

    def fit(self, dataset: GarmentDataset, template: str, config: Any, out_dir: Path, progress: bool = True) -> None:
        ...

    def predict(self, poses: np.ndarray, root_translation: np.ndarray, body_shape: np.ndarray) -> np.ndarray:
        ...

    def save(self, directory: Path) -> None:
        ...

    @classmethod
    def load(cls, directory: Path) -> "Baseline":
        ...


# name -> "module:Class" (imported on demand: the image baselines pull in timm and the renderer)
_REGISTRY: dict[str, str] = {
    "lbs": "skinfree.baselines.lbs:LBSBaseline",
    "mlp3d": "skinfree.baselines.regress3d:MLP3DBaseline",
    "gcn3d": "skinfree.baselines.regress3d:GCN3DBaseline",
    "it_lbs": "skinfree.baselines.image_lbs:ITLBSBaseline",
    "lbs_it": "skinfree.baselines.image_lbs:LBSITBaseline",
    "auto_uv": "skinfree.baselines.auto_uv:AutoUVBaseline",
}


def baseline_names() -> list[str]:
    """Names accepted by :func:`get_baseline`."""
    return list(_REGISTRY)


def get_baseline(name: str) -> type:
    """The baseline class called ``name`` (see :func:`baseline_names`)."""
    if name not in _REGISTRY:
        raise SkinfreeError(f"unknown baseline {name!r} (available: {', '.join(_REGISTRY)})")
    mod, cls = _REGISTRY[name].split(":")
    return getattr(importlib.import_module(mod), cls)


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


def dataset_body(dataset: GarmentDataset) -> BodyModel:
    """The body model a dataset was simulated with."""
    from skinfree.body import get_body

    return get_body(dataset.manifest.get("body", "anny"))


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


# --------------------------------------------------------------------------------------------- checkpoints
def config_digest(obj: Any) -> str:
    """A short hash of a JSON-able object (settings + data), to tell whether a trained folder is current."""
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


def resolve_config(cls: type, config: Any) -> Any:
    """``config`` as an instance of dataclass ``cls``: None -> defaults, a dict -> parsed (unknown keys fail)."""
    if config is None:
        return cls()
    if isinstance(config, cls):
        return config
    if isinstance(config, dict):
        return config_from_dict(cls, config)
    raise SkinfreeError(f"a {cls.__name__} config must be a mapping, got {type(config).__name__}")


def save_baseline(directory: str | os.PathLike, name: str, config: Any, meta: dict,
                  net: nn.Module | None, buffers: dict[str, torch.Tensor]) -> None:
    """Write ``model.safetensors`` then ``baseline.json`` (each atomically; the JSON marks completion)."""
    from safetensors.torch import save_file

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    tensors = {f"buf.{k}": v.detach().cpu().contiguous() for k, v in buffers.items()}
    if net is not None:
        tensors.update({f"net.{k}": v.detach().cpu().contiguous() for k, v in net.state_dict().items()})
    with atomic_path(d / _WEIGHTS) as tmp:
        save_file(tensors, str(tmp), metadata={"format": FORMAT, "baseline": name})
    cfg = config_to_dict(config) if dataclasses.is_dataclass(config) else config
    atomic_write_json(d / _JSON, {"format": FORMAT, "version": VERSION, "name": name, "config": cfg, "meta": meta})


def read_baseline(directory: str | os.PathLike) -> tuple[dict, dict[str, torch.Tensor], dict[str, torch.Tensor]]:
    """(json, net state, buffers) of a trained baseline folder, or a one-line error."""
    from safetensors.torch import load_file

    d = Path(directory)
    if not (d / _JSON).exists():
        raise SkinfreeError(f"{d} holds no trained baseline (no {_JSON}; was training finished?)")
    info = read_json(d / _JSON)
    if info.get("format") != FORMAT:
        raise SkinfreeError(f"{d / _JSON} is not a skinfree baseline")
    if info.get("version") != VERSION:
        raise SkinfreeError(f"{d} was written by baseline format version {info.get('version')}, expected {VERSION}")
    try:
        tensors = load_file(str(d / _WEIGHTS))
    except FileNotFoundError:
        raise SkinfreeError(f"{d / _WEIGHTS} is missing") from None
    except Exception as e:  # safetensors raises its own error types for a truncated file
        raise SkinfreeError(f"{d / _WEIGHTS} is corrupt ({type(e).__name__}: {e})") from None
    net = {k[4:]: v for k, v in tensors.items() if k.startswith("net.")}
    bufs = {k[4:]: v for k, v in tensors.items() if k.startswith("buf.")}
    return info, net, bufs


def load_any(directory: str | os.PathLike):
    """Load whichever baseline ``directory`` holds."""
    info, _, _ = read_baseline(directory)
    return get_baseline(info["name"]).load(Path(directory))


def is_trained(directory: str | os.PathLike, name: str, digest: str) -> bool:
    """True if ``directory`` already holds baseline ``name`` trained with the same settings and data."""
    p = Path(directory) / _JSON
    if not p.exists():
        return False
    try:
        info = read_json(p)
    except SkinfreeError:
        return False
    return info.get("name") == name and info.get("meta", {}).get("digest") == digest


# --------------------------------------------------------------------------------------------- training
def _save_train_state(d: Path, net: nn.Module, opt: torch.optim.Optimizer, step: int, digest: str,
                      losses: list[float]) -> None:
    from safetensors.torch import save_file

    sd = opt.state_dict()
    tensors = {f"net.{k}": v.detach().contiguous() for k, v in net.state_dict().items()}
    for i, st in sd["state"].items():
        for k, v in st.items():
            tensors[f"opt.{i}.{k}"] = torch.as_tensor(v).detach().contiguous()
    with atomic_path(d / _STATE) as tmp:
        save_file(tensors, str(tmp))
    atomic_write_json(d / _STATE_JSON, {"step": step, "digest": digest, "losses": losses,
                                        "param_groups": sd["param_groups"]})


def _load_train_state(d: Path, net: nn.Module, opt: torch.optim.Optimizer, digest: str) -> tuple[int, list[float]]:
    from safetensors.torch import load_file

    if not (d / _STATE_JSON).exists() or not (d / _STATE).exists():
        return 0, []
    try:
        info = read_json(d / _STATE_JSON)
        if info.get("digest") != digest:
            return 0, []  # another config or data: start afresh
        t = load_file(str(d / _STATE))
        net.load_state_dict({k[4:]: v for k, v in t.items() if k.startswith("net.")})
        state: dict[int, dict] = {}
        for k, v in t.items():
            if k.startswith("opt."):
                _, i, name = k.split(".", 2)
                state.setdefault(int(i), {})[name] = v
        opt.load_state_dict({"state": state, "param_groups": info["param_groups"]})
        return int(info["step"]), list(info.get("losses", []))
    except Exception:  # a corrupt state only costs the progress, never the run
        return 0, []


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
    start, losses = _load_train_state(out_dir, net, opt, digest)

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
            _save_train_state(out_dir, net, opt, s + 1, digest, losses)
    bar.close()
    net.eval()
    return losses


def clear_train_state(out_dir: Path) -> None:
    """Remove the optimiser state left for resuming (once the finished baseline is saved)."""
    for f in (_STATE, _STATE_JSON):
        (Path(out_dir) / f).unlink(missing_ok=True)


# --------------------------------------------------------------------------------------------- entry points
def fit_baseline(name: str, dataset_dir: str | os.PathLike, template: str, out_dir: str | os.PathLike,
                     config: dict | str | os.PathLike | None = None, overrides: list[str] | tuple[str, ...] = (),
                     progress: bool = True) -> Path:
    """Train baseline ``name`` on the train split of ``template`` in ``dataset_dir``; returns ``out_dir``.

    Args:
        config: a dict, a YAML file path, or None for the baseline's defaults.
        overrides: ``key=value`` strings applied on top (``skinfree.config`` syntax).
    """
    from skinfree.config import apply_overrides

    cls = get_baseline(name)
    data: dict = {}
    if isinstance(config, (str, os.PathLike)):
        import yaml

        try:
            data = yaml.safe_load(Path(config).read_text()) or {}
        except FileNotFoundError:
            raise SkinfreeError(f"config file {config} does not exist") from None
        except yaml.YAMLError as e:
            raise SkinfreeError(f"config file {config} is not valid YAML ({e})") from None
    elif isinstance(config, dict):
        data = dict(config)
    elif config is not None:
        raise SkinfreeError(f"config must be a mapping or a YAML path, got {type(config).__name__}")
    data = apply_overrides(data, list(overrides))
    cfg = config_from_dict(cls.config_class, data)
    ds = GarmentDataset(dataset_dir)
    out = Path(out_dir)
    cls().fit(ds, template, cfg, out, progress=progress)
    return out


def predict_baseline(out_dir: str | os.PathLike, poses: np.ndarray, root_translation: np.ndarray,
                     body_shape: np.ndarray) -> np.ndarray:
    """(T, N, 3) float32 world-frame garment vertices (metres) from the baseline trained in ``out_dir``.

    Args:
        poses: (T, J, 3) axis-angle pose parameters; root_translation: (T, 3) metres; body_shape: (S,).
    """
    return load_any(out_dir).predict(poses, root_translation, body_shape)


class TorchBaseline:
    """Shared plumbing of the baselines here: config, metadata, buffers, a network, save/load."""

    name: ClassVar[str] = ""
    config_class: ClassVar[type] = object

    def __init__(self) -> None:
        self.config: Any = None
        self.meta: dict = {}
        self.buffers: dict[str, torch.Tensor] = {}
        self.net: nn.Module | None = None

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
