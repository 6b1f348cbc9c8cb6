"""Checkpoints of one network: ``model.safetensors`` (weights), ``optim.pt`` (optimiser, RNG, step),
``state.json`` (step, validation history), saved together or not at all.

A save writes the three files into ``.staging/``, marks it complete, then moves each file into place.
A run killed during the moves is finished on the next load (roll forward); one killed before the
mark leaves the previous checkpoint untouched and the staging folder is discarded.

Run folder::

    RUN/config.json           the TrainConfig (JSON)
    RUN/pos/, RUN/nrm/        one network each: model.safetensors, optim.pt, state.json
    RUN/tb/pos, RUN/tb/nrm    TensorBoard logs
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

import torch
from torch import nn

from skinfree.config import read_config
from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path, atomic_write_json, read_json
from skinfree.model.network import MODALITIES, TransferNet
from skinfree.train.config import TrainConfig

FILES = ("model.safetensors", "optim.pt", "state.json")
FORMAT = "skinfree-transfer-net"
_STAGING = ".staging"
_DONE = "COMPLETE"


def _fsync_dir(d: Path) -> None:
    try:
        fd = os.open(d, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


def recover(ckpt_dir: str | os.PathLike) -> None:
    """Finish or discard a save that was interrupted (see the module docstring)."""
    d = Path(ckpt_dir)
    st = d / _STAGING
    if not st.is_dir():
        return
    if (st / _DONE).exists():
        for f in FILES:
            if (st / f).exists():
                os.replace(st / f, d / f)
        _fsync_dir(d)
    shutil.rmtree(st, ignore_errors=True)


def save_checkpoint(ckpt_dir: str | os.PathLike, model_state: dict[str, torch.Tensor], optim_state: dict,
                    state: dict, metadata: dict[str, str] | None = None) -> None:
    """Write the three files of a checkpoint atomically as one.

    Args:
        model_state: the network's ``state_dict()`` (tensors; saved as safetensors).
        optim_state: optimiser state, RNG states... (``torch.save``-able, tensors and plain values).
        state: JSON-able; must hold ``step``, which is also stamped into the other two files.
    """
    from safetensors.torch import save_file

    d = Path(ckpt_dir)
    d.mkdir(parents=True, exist_ok=True)
    recover(d)
    st = d / _STAGING
    shutil.rmtree(st, ignore_errors=True)
    st.mkdir()
    step = int(state["step"])
    meta = {"format": FORMAT, "step": str(step), **(metadata or {})}
    tensors = {k: v.detach().to("cpu").contiguous() for k, v in model_state.items()}
    try:
        with atomic_path(st / "model.safetensors") as tmp:
            save_file(tensors, str(tmp), metadata=meta)
        with atomic_path(st / "optim.pt") as tmp:
            torch.save({**optim_state, "step": step}, tmp)
        atomic_write_json(st / "state.json", state)
        with atomic_path(st / _DONE) as tmp:
            tmp.write_text(str(step))
        _fsync_dir(st)
    except BaseException:
        shutil.rmtree(st, ignore_errors=True)
        raise
    recover(d)


def has_checkpoint(ckpt_dir: str | os.PathLike) -> bool:
    """True where a (possibly interrupted-but-complete) checkpoint exists."""
    d = Path(ckpt_dir)
    return (d / "state.json").exists() or (d / _STAGING / _DONE).exists()


def load_model_state(path: str | os.PathLike) -> tuple[dict[str, torch.Tensor], dict[str, str]]:
    """Tensors and metadata of a ``model.safetensors``; a corrupt file is a one-line SkinfreeError."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise SkinfreeError(f"checkpoint weights {path} do not exist")
    try:
        with safe_open(str(path), framework="pt", device="cpu") as f:
            meta = dict(f.metadata() or {})
            tensors = {k: f.get_tensor(k) for k in f.keys()}
    except Exception as e:
        raise SkinfreeError(f"checkpoint weights {path} are corrupt ({str(e).splitlines()[0][:160]})") from None
    return tensors, meta


def load_checkpoint(ckpt_dir: str | os.PathLike, with_optim: bool = True
                    ) -> tuple[dict[str, torch.Tensor], dict | None, dict]:
    """(model state, optimiser state or None, state.json) of a checkpoint, checked for consistency."""
    d = Path(ckpt_dir)
    if (d / _STAGING).is_dir():
        try:
            recover(d)
        except OSError:  # read-only run folder: read the finished save where it lies
            if (d / _STAGING / _DONE).exists():
                d = d / _STAGING
    if not (d / "state.json").exists():
        raise SkinfreeError(f"no checkpoint in {d}")
    state = read_json(d / "state.json")
    if not isinstance(state, dict) or "step" not in state:
        raise SkinfreeError(f"{d / 'state.json'} is not a checkpoint state")
    tensors, meta = load_model_state(d / "model.safetensors")
    if meta.get("format") != FORMAT:
        raise SkinfreeError(f"{d / 'model.safetensors'} is not a skinfree transfer network")
    if int(meta.get("step", -1)) != int(state["step"]):
        raise SkinfreeError(f"checkpoint in {d} is inconsistent: weights of step {meta.get('step')}, "
                            f"state of step {state['step']}")
    optim = None
    if with_optim:
        p = d / "optim.pt"
        try:
            optim = torch.load(p, map_location="cpu", weights_only=True)
        except FileNotFoundError:
            raise SkinfreeError(f"{p} does not exist (cannot resume)") from None
        except Exception as e:
            raise SkinfreeError(f"{p} is corrupt ({type(e).__name__}: {str(e).splitlines()[0][:160]})") from None
        if not isinstance(optim, dict) or int(optim.get("step", -1)) != int(state["step"]):
            raise SkinfreeError(f"checkpoint in {d} is inconsistent: optimiser state of another step")
    return tensors, optim, state


def load_weights_into(net: nn.Module, tensors: dict[str, torch.Tensor], where: Any) -> None:
    """``net.load_state_dict`` with missing/unexpected/mis-shaped keys as one-line SkinfreeErrors."""
    ridge = getattr(net, "ridge", None)
    if ridge is not None:  # its buffers are per garment: make room for the ones saved
        ridge.prepare(tensors, "ridge.")
    own = net.state_dict()
    if "residual_scale" in own and "residual_scale" not in tensors:  # saved before the scale existed: 1
        tensors = {**tensors, "residual_scale": torch.ones_like(own["residual_scale"])}
    if "offset_scale" in own and "offset_scale" not in tensors:  # saved before the pixel path's offsets: unused
        tensors = {**tensors, "offset_scale": torch.ones_like(own["offset_scale"])}
    missing = [k for k in own if k not in tensors]
    unexpected = [k for k in tensors if k not in own]
    bad = [k for k in tensors if k in own and tuple(tensors[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or bad:
        what = (f"missing {missing[0]}" if missing else f"unexpected {unexpected[0]}" if unexpected else
                f"{bad[0]} has shape {tuple(tensors[bad[0]].shape)}, expected {tuple(own[bad[0]].shape)}")
        raise SkinfreeError(f"weights in {where} do not fit the configured network: {what}")
    net.load_state_dict(tensors, strict=True)


def load_run(run_dir: str | os.PathLike, device: str | torch.device = "cpu",
             modalities: tuple[str, ...] | None = None) -> tuple[dict[str, nn.Module], Any]:
    """Trained networks of a run folder, in eval mode.

    Returns:
        ``({"pos": TransferNet, "nrm": TransferNet}, TrainConfig)`` with the modalities that were
        trained (or those asked for; a missing one is a SkinfreeError).
    """
    run = Path(run_dir)
    if not (run / "config.json").exists():
        raise SkinfreeError(f"{run} is not a training run (no config.json)")
    cfg = read_config(TrainConfig, run / "config.json")
    wanted = modalities or tuple(m for m in MODALITIES if has_checkpoint(run / m))
    if not wanted:
        raise SkinfreeError(f"{run} holds no trained network yet")
    models: dict[str, nn.Module] = {}
    for m in wanted:
        if not has_checkpoint(run / m):
            raise SkinfreeError(f"{run} has no trained {m!r} network")
        tensors, _, _ = load_checkpoint(run / m, with_optim=False)
        net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False)
        load_weights_into(net, tensors, run / m / "model.safetensors")
        models[m] = net.to(device).eval()
    return models, cfg
