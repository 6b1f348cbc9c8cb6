"""How a trained baseline is stored, and the optimiser state that makes its training resumable.

A trained baseline is a folder::

    OUT/baseline.json          name, config, metadata (written last: its presence means "trained")
    OUT/model.safetensors      network weights (``net.*``) and fixed arrays (``buf.*``: template, weights...)
    OUT/.train_state.*         optimiser state while training (resumed after a kill, removed when done)
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path
from typing import Any

import torch
from torch import nn

from skinfree.config import config_from_dict, config_to_dict
from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path, atomic_write_json, read_json

FORMAT = "skinfree-baseline"
VERSION = 1
_JSON = "baseline.json"
_WEIGHTS = "model.safetensors"
_STATE = ".train_state.safetensors"
_STATE_JSON = ".train_state.json"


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
def save_train_state(d: Path, net: nn.Module, opt: torch.optim.Optimizer, step: int, digest: str,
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


def load_train_state(d: Path, net: nn.Module, opt: torch.optim.Optimizer, digest: str) -> tuple[int, list[float]]:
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


def clear_train_state(out_dir: Path) -> None:
    """Remove the optimiser state left for resuming (once the finished baseline is saved)."""
    for f in (_STATE, _STATE_JSON):
        (Path(out_dir) / f).unlink(missing_ok=True)


