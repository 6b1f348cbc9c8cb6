"""Training configuration: the images, the model, the data, the optimiser and the schedule, as dataclasses.

The dataclass defaults are the small CPU configuration (``configs/cpu.yaml``); ``configs/paper.yaml``
is the paper's (256x256, DINO ViT-S/16, K=4, Adam 1e-4, 100k iterations; for GPUs).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import ClassVar, Literal

from skinfree.config import apply_overrides, config_from_dict, config_to_dict, load_config, move_keys
from skinfree.errors import SkinfreeError
from skinfree.model.config import ModelConfig, cpu_model_config
from skinfree.render.cameras import FOV_DEG, MARGIN
from skinfree.render.config import RenderConfig


@dataclass
class DataConfig:
    """Where samples come from.

    Attributes:
        val_split: dataset split whose clips validate (held out from training; ``val``, where choices are made,
            never ``test``); None: no validation. A dataset made before it had a validation split trains
            without validation, and says so.
        val_max_frames: validate on at most this many frames, evenly spaced over the split.
        train_max_frames: train on at most this many frames, evenly spaced (None: all).
        cache: keep each frame's images in memory after first use (rendering is the slow part).
        num_workers: DataLoader worker processes for the first pass (0: in the main process).
        templates: train and validate on these garments only (None: every garment of the dataset). The
            paper trains one model per garment; one model over several garments also works.
    """

    val_split: str | None = "val"
    val_max_frames: int = 96
    train_max_frames: int | None = None
    cache: bool = True
    num_workers: int = 0
    templates: list[str] | None = None


@dataclass
class OptimConfig:
    """Adam, as in the paper, with optional warm-up, cosine decay and gradient clipping."""

    lr: float = 3e-4
    betas: tuple[float, float] = (0.9, 0.999)
    weight_decay: float = 0.0
    warmup_steps: int = 20
    schedule: Literal["constant", "cosine"] = "cosine"
    min_lr_ratio: float = 0.1
    grad_clip: float = 1.0


# the release that removed the base's options measured worse (the linear part's history, the per-side kernels)
REMOVED_IN = "0.2"


@dataclass
class TrainConfig:
    """Everything a training run needs; saved as ``RUN/config.json``.

    Attributes:
        render: the images (size, camera framing) the networks train and predict on.
        iterations: optimiser steps per network (f_p and f_n are trained one after the other).
        batch_size: global batch in frames (each frame holds V views); divided among processes.
        seed: seeds the initial weights and the sample order (identical across processes).
        val_every, ckpt_every, log_every: periods in steps (the last step always validates and saves).
        max_minutes: stop (and save) a network's training after this many minutes; None: no limit.
            Stopping by time depends on the machine's speed: use ``iterations`` for reproducible runs.
        device: ``"auto"`` (CUDA when present), ``"cpu"`` or ``"cuda"``.
        precision: ``"bf16"`` autocasts the forward pass (GPUs); ``"fp32"`` everywhere else.
        threads: torch intra-op threads on the CPU (None: torch's default). The CPU default is 1: on
            the shared 2-core machine one thread trained 3x faster than two.
    """

    render: RenderConfig = field(default_factory=RenderConfig)
    model: ModelConfig = field(default_factory=cpu_model_config)
    data: DataConfig = field(default_factory=DataConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    iterations: int = 250
    batch_size: int = 8
    seed: int = 0
    val_every: int = 50
    ckpt_every: int = 50
    log_every: int = 10
    max_minutes: float | None = None
    device: Literal["auto", "cpu", "cuda"] = "auto"
    precision: Literal["fp32", "bf16"] = "fp32"
    threads: int | None = 1

    # settings that moved, old dotted key -> new: files and runs written before read as the new layout
    MOVED_KEYS: ClassVar[dict[str, str]] = {"model.image_size": "render.image_size"}
    # settings that were removed, dotted key -> (the value every run had unless set, the release that removed
    # them): files and runs holding that value still read (with a warning), any other value is refused
    REMOVED_KEYS: ClassVar[dict[str, tuple[object, str]]] = {"model.base_history_linear": (0.0, REMOVED_IN),
                                                             "model.base_side_kernel": (0.0, REMOVED_IN),
                                                             "model.base_side_components": (32, REMOVED_IN)}

    def validate(self) -> None:
        self.model.check_image_size(self.render.image_size)
        if self.iterations < 0 or self.batch_size < 1:
            raise SkinfreeError("iterations must be >= 0 and batch_size >= 1")
        for k in ("val_every", "ckpt_every", "log_every"):
            if getattr(self, k) < 1:
                raise SkinfreeError(f"{k} must be >= 1")


# Keys that may change when a run is resumed: they do not alter the steps already taken.
RESUMABLE_KEYS = ("iterations", "val_every", "ckpt_every", "log_every", "max_minutes", "threads",
                  "data.num_workers", "data.cache", "device")


def paper_config() -> TrainConfig:
    """The paper's configuration (§4.1): 256x256 images, DINO ViT-S/16 (last two blocks trained),
    K=4 refinement blocks, Adam with learning rate 1e-4 for 100k iterations."""
    return TrainConfig(
        render=RenderConfig(image_size=256),
        model=ModelConfig(),  # its defaults are the paper network
        data=DataConfig(val_max_frames=256, cache=False, num_workers=4),
        optim=OptimConfig(lr=1e-4, warmup_steps=0, schedule="constant", grad_clip=0.0),
        iterations=100_000, batch_size=8, val_every=2000, ckpt_every=2000, log_every=50,
        precision="fp32", threads=None,
    )


PRESETS = {"cpu": TrainConfig, "paper": paper_config}


def resolve_config_path(config: str | os.PathLike | None) -> Path | None:
    """A YAML path, or a preset name (``cpu``/``paper``) looked up in the repository's ``configs/``."""
    if config is None:
        return None
    p = Path(config)
    if p.is_file():
        return p
    if str(config) in PRESETS:
        repo_cfg = Path(__file__).resolve().parents[3] / "configs" / f"{config}.yaml"
        if repo_cfg.is_file():
            return repo_cfg
        return None
    raise SkinfreeError(f"config {config} is neither a file nor a preset ({', '.join(PRESETS)})")


def make_train_config(config: str | os.PathLike | None = None, overrides: list[str] | tuple[str, ...] = ()
                      ) -> TrainConfig:
    """Training config from a YAML file or preset name (None: the CPU default) plus overrides."""
    path = resolve_config_path(config)
    if path is None and config is not None:  # preset without the repository's configs/ folder
        base = config_to_dict(PRESETS[str(config)]())
        return config_from_dict(TrainConfig, apply_overrides(base, list(overrides), TrainConfig))
    return load_config(TrainConfig, path, overrides)


# Keys added after runs were first recorded, with the value every earlier run implicitly had: identities
# leave them out at that value, so adding a setting does not make finished models look stale.
# (base_anchor_fill matters only with base_anchor, whose two earlier runs were without it.)
ADDED_KEYS: dict[str, object] = {"model.refine.cross_pos": False, "model.base_anchor": False,
                                 "model.base_anchor_fill": True, "model.base_kernel": 0.0,
                                 "model.base_kernel_width": 0.5, "model.base_kernel_rank": 0,
                                 "render.fov_deg": FOV_DEG, "render.margin": MARGIN, "model.base_history": [],
                                 "model.base_anchor_gain": 0.0, "model.base_anchor_gain_loose_only": False,
                                 "model.base_garment_bones": False, "model.residual_scale": 1.0,
                                 "model.base_crossfit": 0, "model.decoder.skip_channels": 0}
# Added keys that change nothing while another setting is off: left out of identities then, whatever their value
# (a linear ridge is the same model whichever kernel rank the config carries).
INERT_UNLESS: dict[str, tuple[str, object]] = {"model.base_anchor_fill": ("model.base_anchor", False),
                                               "model.base_anchor_gain": ("model.base_anchor", False),
                                               "model.base_anchor_gain_loose_only": ("model.base_anchor_gain", 0.0),
                                               "model.base_kernel_width": ("model.base_kernel", 0.0),
                                               "model.base_kernel_rank": ("model.base_kernel", 0.0),
                                               "model.base_history": ("model.base_kernel", 0.0),
                                               "model.base_crossfit": ("model.base", "template"),
                                               "model.base_garment_bones": ("model.base", "template")}
# (base_history also does nothing under base: template, which refuses a kernel anyway)


def _node(d: dict, key: str) -> tuple[dict, str]:
    *path, last = key.split(".")
    for p in path:
        d = d.get(p, {})
    return d, last


def identity_dict(cfg: TrainConfig) -> dict:
    """``config_to_dict(cfg)`` without the :data:`ADDED_KEYS` that hold their original value or, by
    :data:`INERT_UNLESS`, have no effect, and with the settings of ``TrainConfig.MOVED_KEYS`` at their old
    keys (for digests and for comparing a saved run with a config: neither changes when a setting is added
    or moved)."""
    d = move_keys(TrainConfig, config_to_dict(cfg), back=True)

    def get(key: str):
        node, last = _node(d, key)
        return node.get(last, ADDED_KEYS.get(key))

    def inert(key: str) -> bool:  # its switch is off, or is itself inert
        if key not in INERT_UNLESS:
            return False
        switch, off = INERT_UNLESS[key]
        return get(switch) == off or inert(switch)

    drop = [key for key, old in ADDED_KEYS.items() if get(key) == old or inert(key)]
    for key in drop:  # after all checks: a key may be the switch of another
        node, last = _node(d, key)
        node.pop(last, None)
    return {k: v for k, v in d.items() if v != {}}  # a section left empty held only new or moved keys


def config_differences(a: TrainConfig, b: TrainConfig, ignore: tuple[str, ...] = RESUMABLE_KEYS) -> list[str]:
    """Dotted keys whose values differ between two configs (keys in ``ignore`` skipped)."""
    out: list[str] = []

    def walk(x: dict, y: dict, pre: str) -> None:
        for k in sorted(set(x) | set(y)):
            key = pre + k
            if key in ignore:
                continue
            if isinstance(x.get(k), dict) and isinstance(y.get(k), dict):
                walk(x[k], y[k], key + ".")
            elif x.get(k) != y.get(k):
                out.append(key)

    walk(identity_dict(a), identity_dict(b), "")
    return [TrainConfig.MOVED_KEYS.get(k, k) for k in out]  # named as the user sets them
