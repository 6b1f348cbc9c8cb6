"""The one train-a-run recipe, and the run folder's record of its dataset.

A run folder ``RUN/`` holds ``config.json``, ``pos/`` and ``nrm/`` (checkpoints), ``tb/`` and ``dataset.json``:
the dataset, image size, camera framing and position encoding the networks were trained with, which
prediction reuses so that images decode with the encoding the networks saw. ``skinfree train``, the demo, the
benchmark and the image baselines all train through :func:`train_run` or :func:`train_frames`, so the frame
caps (``data.train_max_frames``, ``data.val_max_frames``) and the recorded encoding are the same everywhere.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Callable, Sequence

from torch.utils.data import Dataset

from skinfree.io import atomic_write_json, read_json
from skinfree.render.encoding import PositionEncoding
from skinfree.render.config import RenderConfig
from skinfree.render.image_dataset import RenderCache
from skinfree.train.config import TrainConfig, make_train_config
from skinfree.train.data import build_frame_datasets, evenly_spaced
from skinfree.train.trainer import check_modality, ensure_logging, prepare_run, train_prepared

RUN_DATA_FILE = "dataset.json"


def record_run_dataset(run_dir: str | os.PathLike, dataset_dir: str | os.PathLike, render: RenderConfig,
                       encoding: PositionEncoding | None = None) -> None:
    """Write ``RUN/dataset.json``: the dataset, image size, camera framing and position encoding of a run
    rendered as ``render`` asks.

    Pass the training images' ``encoding`` when clips may still be finishing: the dataset's own encoding
    follows its finished clips.
    """
    cache = RenderCache(dataset_dir, render.image_size, render.fov_deg, render.margin, encoding=encoding)
    atomic_write_json(Path(run_dir) / RUN_DATA_FILE, {
        "dataset": str(Path(dataset_dir).resolve()),
        "image_size": render.image_size,
        "fov_deg": cache.fov_deg,
        "margin": cache.margin,
        "encoding": cache.encoding().to_dict(),
        "templates": cache.dataset.template_names,
    })


def run_templates(run_dir: str | os.PathLike) -> list[str] | None:
    """The garments a training run was restricted to (``data.templates``); None: all of its dataset."""
    p = Path(run_dir) / "config.json"
    if not p.exists():
        return None
    t = (read_json(p).get("data") or {}).get("templates")
    return list(t) if t else None


def train_frames(cfg: TrainConfig, train_ds: Dataset, val_ds: Dataset | None, run_dir: str | os.PathLike,
                 modality: str = "both", resume: bool = False, quiet: bool = False,
                 on_step: Callable[[str, int], None] | None = None) -> Path:
    """Train on frame datasets already built, capped to ``cfg.data.train_max_frames`` / ``val_max_frames``
    (evenly spaced); ``cfg`` must come from :func:`~skinfree.train.trainer.prepare_run`. Returns the run."""
    train_ds = evenly_spaced(train_ds, cfg.data.train_max_frames)
    if val_ds is not None:
        val_ds = evenly_spaced(val_ds, cfg.data.val_max_frames)
    return train_prepared(cfg, train_ds, val_ds, run_dir, modality=modality, resume=resume, quiet=quiet,
                          on_step=on_step)


def train_run(run_dir: str | os.PathLike, data_dir: str | os.PathLike,
              config: TrainConfig | str | os.PathLike | None = None, overrides: Sequence[str] = (),
              resume: bool = False, modality: str = "both", quiet: bool = False,
              on_step: Callable[[str, int], None] | None = None) -> Path:
    """Train f_p and/or f_n on the dataset folder ``data_dir`` into the run folder ``run_dir``.

    Args:
        config: a :class:`TrainConfig`, a YAML file or a preset name (``cpu``, ``paper``), plus
            ``overrides``; None: the defaults, or the run's saved config (plus ``overrides``) when resuming.
        overrides: ``"a.b=value"`` strings applied on top of a config file or preset.
        resume: continue the run from its checkpoints (only ``RESUMABLE_KEYS`` may differ from its config).
        modality: ``"pos"``, ``"nrm"`` or ``"both"``.
        quiet: no progress bars.
        on_step: called with (modality, step) after every optimiser step.

    Returns:
        The run folder. ``RUN/dataset.json`` is written before training (a new run, or one without it), so
        a run is usable for prediction as soon as it has weights.
    """
    ensure_logging()
    check_modality(modality)
    run = Path(run_dir)
    cfg = config if isinstance(config, TrainConfig) else None
    if cfg is None and (config is not None or not resume):
        cfg = make_train_config(config, list(overrides))
    cfg = prepare_run(run, cfg, resume, overrides)
    train_ds, val_ds = build_frame_datasets(data_dir, cfg.render, cfg.data.val_split, cfg.data.templates,
                                            cfg.model.history_lags())
    run.mkdir(parents=True, exist_ok=True)
    if not resume or not (run / RUN_DATA_FILE).exists():
        record_run_dataset(run, data_dir, cfg.render, encoding=train_ds.encoding())
    return train_frames(cfg, train_ds, val_ds, run, modality=modality, resume=resume, quiet=quiet, on_step=on_step)
