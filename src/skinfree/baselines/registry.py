"""The baselines by name: the interface every baseline has, the registry, and fitting / predicting by name."""

from __future__ import annotations

import importlib
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from skinfree.baselines.store import read_baseline
from skinfree.config import apply_overrides, config_from_dict
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError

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


@dataclass(frozen=True)
class BaselineInfo:
    """A registered baseline.

    Attributes:
        target: ``"module:Class"`` of its class, imported on demand (the image baselines pull in timm and the
            renderer).
        label: its name in tables and reports.
        networks: image-transfer networks it trains (0: none; weighs its cost in the benchmark).
    """

    target: str
    label: str
    networks: int = 0


#: Every baseline by name, in the order tables list them: the one list of their names.
BASELINES: dict[str, BaselineInfo] = {
    "lbs": BaselineInfo("skinfree.baselines.lbs:LBSBaseline", "LBS + displacement"),
    "mlp3d": BaselineInfo("skinfree.baselines.regress3d:MLP3DBaseline", "3D MLP"),
    "gcn3d": BaselineInfo("skinfree.baselines.regress3d:GCN3DBaseline", "3D GCN"),
    "it_lbs": BaselineInfo("skinfree.baselines.image_lbs:ITLBSBaseline", "IT + LBS", networks=2),
    "lbs_it": BaselineInfo("skinfree.baselines.image_lbs:LBSITBaseline", "LBS + IT", networks=2),
    "it_lbs_base": BaselineInfo("skinfree.baselines.image_lbs:ITLBSOurBase", "IT + LBS, our base", networks=2),
    "lbs_it_base": BaselineInfo("skinfree.baselines.image_lbs:LBSITOurBase", "LBS + IT, our base", networks=2),
    "auto_uv": BaselineInfo("skinfree.baselines.auto_uv:AutoUVBaseline", "Auto-UV", networks=2),
}


def baseline_names() -> list[str]:
    """Names accepted by :func:`get_baseline` (the keys of :data:`BASELINES`)."""
    return list(BASELINES)


def get_baseline(name: str) -> type:
    """The baseline class called ``name`` (see :func:`baseline_names`)."""
    if name not in BASELINES:
        raise SkinfreeError(f"unknown baseline {name!r} (available: {', '.join(BASELINES)})")
    mod, cls = BASELINES[name].target.split(":")
    return getattr(importlib.import_module(mod), cls)


def load_any(directory: str | os.PathLike):
    """Load whichever baseline ``directory`` holds."""
    info, _, _ = read_baseline(directory)
    return get_baseline(info["name"]).load(Path(directory))



# --------------------------------------------------------------------------------------------- entry points
def fit_baseline(name: str, dataset_dir: str | os.PathLike, template: str, out_dir: str | os.PathLike,
                     config: dict | str | os.PathLike | None = None, overrides: list[str] | tuple[str, ...] = (),
                     progress: bool = True) -> Path:
    """Train baseline ``name`` on the train split of ``template`` in ``dataset_dir``; returns ``out_dir``.

    Args:
        config: a dict, a YAML file path, or None for the baseline's defaults.
        overrides: ``key=value`` strings applied on top (``skinfree.config`` syntax).
    """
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


