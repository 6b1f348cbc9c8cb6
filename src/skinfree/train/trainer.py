"""Training loop of the transfer networks: seeded, resumable, data-parallel under ``torchrun``.

f_p (positions) and f_n (normals) are independent models (paper §3.2) trained one after the other
into ``RUN/pos`` and ``RUN/nrm``. Under ``torchrun --nproc_per_node=N`` the same command trains with
DistributedDataParallel (gloo on CPUs, NCCL on GPUs): the global batch ``batch_size`` is split among
the processes and every process sees exactly the samples a single-process run would.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import signal
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

import numpy as np
import torch
import torch.distributed as tdist
from torch.utils.data import DataLoader, Dataset

from skinfree.config import apply_overrides, config_from_dict, config_to_dict, read_config, save_config
from skinfree.errors import SkinfreeError
from skinfree.model.linear_base import RidgeBase
from skinfree.model.loss import masked_l1, masked_mae_sums
from skinfree.model.network import MODALITIES, TransferNet, predict_views
from skinfree.model.predictor import warn_if_emulated_bf16
from skinfree.train.checkpoint import has_checkpoint, load_checkpoint, load_weights_into, save_checkpoint
from skinfree.train.config import RESUMABLE_KEYS, TrainConfig, config_differences
from skinfree.train.data import CachedModality, SampleSchedule, check_item, collate, history_key, modality_keys

log = logging.getLogger("skinfree.train")

_MODALITY_SEED = {"pos": 0, "nrm": 1}


class TrainingInterrupted(SkinfreeError):
    """SIGINT/SIGTERM stopped training; a checkpoint of the last finished step was saved."""


# --------------------------------------------------------------------------------------------------
# processes
@dataclass
class DistInfo:
    """This process's place in a (possibly single-process) data-parallel job."""

    rank: int = 0
    world: int = 1
    local_rank: int = 0
    device: torch.device = torch.device("cpu")
    owns_group: bool = False

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def setup_distributed(device_kind: str) -> DistInfo:
    """Join the process group that ``torchrun`` describes in the environment (or run alone)."""
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local = int(os.environ.get("LOCAL_RANK", "0"))
    use_cuda = device_kind == "cuda" or (device_kind == "auto" and torch.cuda.is_available())
    if device_kind == "cuda" and not torch.cuda.is_available():
        raise SkinfreeError("device=cuda but no CUDA device is available")
    device = torch.device(f"cuda:{local}" if use_cuda else "cpu")
    if use_cuda:
        torch.cuda.set_device(device)
    owns = False
    if world > 1 and not (tdist.is_available() and tdist.is_initialized()):
        backend = "nccl" if use_cuda else "gloo"
        tdist.init_process_group(backend=backend)
        owns = True
    return DistInfo(rank, world, local, device, owns)


def _barrier(d: DistInfo) -> None:
    if d.world > 1:
        tdist.barrier()


def _all_sum(d: DistInfo, values: Sequence[float]) -> list[float]:
    if d.world == 1:
        return list(values)
    t = torch.tensor(values, dtype=torch.float64, device=d.device if d.device.type == "cuda" else "cpu")
    tdist.all_reduce(t)
    return t.tolist()


class _StopFlag:
    """SIGINT/SIGTERM ask training to save and stop at the next step boundary (a second SIGINT
    interrupts at once)."""

    def __init__(self) -> None:
        self.requested = False
        self._old: dict[int, object] = {}

    def __enter__(self) -> "_StopFlag":
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handle)
        return self

    def _handle(self, signum: int, frame: object) -> None:
        if self.requested and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.requested = True

    def __exit__(self, *exc: object) -> None:
        for sig, h in self._old.items():
            signal.signal(sig, h)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------------
# pieces of one network's training
def lr_at(cfg: TrainConfig, step: int) -> float:
    """Learning rate for optimiser step ``step`` (0-based): linear warm-up, then constant or cosine."""
    o = cfg.optim
    if o.warmup_steps > 0 and step < o.warmup_steps:
        return o.lr * (step + 1) / o.warmup_steps
    if o.schedule == "constant":
        return o.lr
    span = max(1, cfg.iterations - o.warmup_steps)
    t = min(1.0, (step - o.warmup_steps) / span)
    return o.lr * (o.min_lr_ratio + (1 - o.min_lr_ratio) * 0.5 * (1 + math.cos(math.pi * t)))


def _to(batch: dict, keys: Sequence[str], device: torch.device) -> list[torch.Tensor]:
    return [batch[k].to(device, non_blocking=True).float() for k in keys]


def _history(batch: dict, modality: str, device: torch.device) -> torch.Tensor | None:
    """The batch's earlier body images (``model.base_history``), if its items carry them."""
    h = batch.get(history_key(modality))
    return None if h is None else h.to(device, non_blocking=True).float()


def _autocast(cfg: TrainConfig, device: torch.device):
    if cfg.precision == "bf16":
        warn_if_emulated_bf16(device, "training runs")
        return torch.autocast(device_type=device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


@torch.no_grad()
def evaluate_network(net: TransferNet, ds: Dataset, modality: str, batch_size: int = 8,
                     device: torch.device | str = "cpu", dist: DistInfo | None = None) -> dict[str, float]:
    """Masked L1 of ``net`` and of the copy-the-template baseline over ``ds``.

    Returns:
        ``mae``: mean |prediction - target| per valid (silhouette) pixel and channel, in image units
        ([0, 1]); ``baseline_mae``: the same for the template image itself; ``base_mae``: for the network's
        ridge base alone (the template where it has none), what the network must beat; ``loss``: the mean
        training objective (:func:`masked_l1`); ``frames``: how many frames were evaluated.
    """
    dist = dist or DistInfo(device=torch.device(device))
    was_training = net.training
    net.eval()
    keys = modality_keys(modality)
    err = base = ridge_err = cnt = loss = 0.0
    n = 0
    idx = list(range(dist.rank, len(ds), dist.world))  # type: ignore[arg-type]
    for s in range(0, len(idx), batch_size):
        batch = collate([ds[i] for i in idx[s:s + batch_size]])
        tmpl, body, tgt, mask = _to(batch, keys, dist.device)
        ridge = (net.ridge(batch["template"], body, _history(batch, modality, dist.device))
                 if net.ridge is not None else None)  # once: the prediction adds its residual to it
        pred = predict_views(net, tmpl, body, names=batch.get("template"), base=ridge).float()
        e, c = masked_mae_sums(pred, tgt, mask)
        b, _ = masked_mae_sums(tmpl, tgt, mask)
        r = masked_mae_sums(ridge.float(), tgt, mask)[0] if ridge is not None else b
        err, base, ridge_err, cnt = err + e, base + b, ridge_err + r, cnt + c
        loss += float(masked_l1(pred, tgt, mask).sum())
        n += tmpl.shape[0]
    err, base, ridge_err, cnt, loss, n = _all_sum(dist, [err, base, ridge_err, cnt, loss, float(n)])
    net.train(was_training)
    if n == 0:
        return {"mae": float("nan"), "baseline_mae": float("nan"), "base_mae": float("nan"), "loss": float("nan"),
                "frames": 0}
    return {"mae": err / max(cnt, 1e-12), "baseline_mae": base / max(cnt, 1e-12),
            "base_mae": ridge_err / max(cnt, 1e-12), "loss": loss / n, "frames": int(n)}


class _WithBase(Dataset):
    """Items of ``ds`` with ``base`` (V, 3, H, W): the cross-fitted base image the network trains over."""

    def __init__(self, ds: Dataset, bases: torch.Tensor) -> None:
        self.dataset, self.bases = ds, bases

    def __len__(self) -> int:
        return len(self.dataset)  # type: ignore[arg-type]

    def __getitem__(self, i: int) -> dict:
        return {**self.dataset[i], "base": self.bases[i]}


class _BatchSampler:
    def __init__(self, sched: SampleSchedule, start: int, stop: int, d: DistInfo) -> None:
        self.sched, self.start, self.stop, self.d = sched, start, stop, d

    def __iter__(self) -> Iterator[list[int]]:
        return self.sched.batches(self.start, self.stop, self.d.rank, self.d.world)

    def __len__(self) -> int:
        return max(0, self.stop - self.start)


def _batches(cfg: TrainConfig, ds: Dataset, sched: SampleSchedule, start: int, d: DistInfo
             ) -> Iterator[dict]:
    if isinstance(ds, CachedModality) or cfg.data.num_workers <= 0:
        for idx in sched.batches(start, cfg.iterations, d.rank, d.world):
            yield collate([ds[i] for i in idx])
    else:
        loader = DataLoader(ds, batch_sampler=_BatchSampler(sched, start, cfg.iterations, d),
                            num_workers=cfg.data.num_workers, collate_fn=collate,
                            pin_memory=d.device.type == "cuda")
        yield from loader


def _rng_state(device: torch.device) -> dict:
    out = {"cpu": torch.get_rng_state()}
    if device.type == "cuda":
        out["cuda"] = torch.cuda.get_rng_state(device)
    return out


def _set_rng_state(s: dict, device: torch.device) -> None:
    torch.set_rng_state(s["cpu"])
    if device.type == "cuda" and "cuda" in s:
        torch.cuda.set_rng_state(s["cuda"], device)


def _frame_dataset(ds: Dataset):
    """The frame dataset with a render cache under a subset or cache of one (None: none)."""
    while not hasattr(ds, "cache") and (hasattr(ds, "dataset") or hasattr(ds, "base")):
        ds = getattr(ds, "dataset", None) or getattr(ds, "base")
    return ds if hasattr(ds, "cache") else None


def template_looseness(ds: Dataset) -> dict[str, bool]:
    """{template: loose} of the garments a frame dataset (or a subset or cache of one) draws from."""
    ds = _frame_dataset(ds)
    if ds is None:
        return {}
    data = ds.cache.dataset  # type: ignore[attr-defined]
    return {t: bool(data.template(t).loose) for t in ds.templates}  # type: ignore[attr-defined]


def _ridge_inputs(ds: Dataset, items: list[dict], idx: list[int], g: str, modality: str, ridge) -> dict:
    """The tensors :meth:`RidgeBase.fit` takes for frames ``idx`` of garment ``g``."""
    hkey = history_key(modality)
    out = {"body": torch.stack([items[i][f"body_{modality}"] for i in idx]).float(),
           "target": torch.stack([items[i][f"target_{modality}"] for i in idx]).float(), "history": None,
           "weight": None}
    if ridge.uses_history():
        if hkey not in items[idx[0]]:
            raise SkinfreeError(f"model.base_history needs dataset items with {hkey!r} (the body images of "
                                f"earlier frames); this dataset's items have none (set model.base_history=[] "
                                f"to use the current frame only)")
        out["history"] = torch.stack([items[i][hkey] for i in idx]).float()
    if ridge.garment_bones:
        fds = _frame_dataset(ds)
        if fds is None:
            raise SkinfreeError("model.base_garment_bones needs a rendered dataset (its body raster and "
                                "skinning); set it to false")
        out["weight"] = fds.garment_bone_weight(g)  # type: ignore[attr-defined]
    return out


def _fit_group(ridge, ds: Dataset, items: list[dict], idx: list[int], g: str, modality: str, loose: bool) -> dict:
    x = _ridge_inputs(ds, items, idx, g, modality, ridge)
    return ridge.fit(g, x["body"], x["target"], items[idx[0]]["mask"].float(),
                     items[idx[0]][f"template_{modality}"].float(), x["history"], loose, x["weight"])


def _garment_groups(items: list[dict]) -> dict[str, list[int]]:
    groups: dict[str, list[int]] = {}
    for i, it in enumerate(items):
        groups.setdefault(str(it["template"]), []).append(i)
    return groups


@torch.no_grad()
def fit_ridge_base(net: TransferNet, ds: Dataset, modality: str, quiet: bool = False) -> dict[str, dict]:
    """Fit the network's ridge base (``model.base: ridge``) on every frame of ``ds``, per garment (a loose one
    as such, :func:`template_looseness`); every process fits the same base from the same frames, so
    data-parallel replicas agree."""
    loose = template_looseness(ds)
    items = [ds[i] for i in range(len(ds))]  # type: ignore[arg-type]
    out = {}
    net.ridge.for_modality(modality)  # type: ignore[union-attr]
    for g, idx in _garment_groups(items).items():
        out[g] = _fit_group(net.ridge, ds, items, idx, g, modality, loose.get(g, False))
        if not quiet:
            log.info("%s: ridge base for %s from %d frames, %d components, train masked L1 %.5f", modality, g,
                     out[g]["frames"], out[g]["components"], out[g]["train_mae"])
    net.ridge.to(next(net.parameters()).device)  # type: ignore[union-attr]
    return out


def crossfit_folds(clip_ids: Sequence[str], folds: int) -> np.ndarray:
    """(F,) fold of each frame, 0..folds-1: the sorted clips are dealt out in turn, so a clip's frames share a
    fold (fewer clips than folds: one clip a fold)."""
    clips = sorted(set(clip_ids))
    fold = {c: i % max(1, min(folds, len(clips))) for i, c in enumerate(clips)}
    return np.array([fold[c] for c in clip_ids], dtype=np.int64)


@torch.no_grad()
def crossfit_bases(cfg: TrainConfig, ds: Dataset, modality: str) -> torch.Tensor:
    """(N, V, 3, H, W) base image of every item of ``ds``, each predicted by a ridge base fitted on the clips of
    the other ``model.base_crossfit`` folds of its garment (out-of-fold: the base's error on motion it has not
    seen, which is what the network meets at prediction time)."""
    loose = template_looseness(ds)
    items = [ds[i] for i in range(len(ds))]  # type: ignore[arg-type]
    hkey = history_key(modality)
    out = torch.zeros(len(items), *items[0][f"target_{modality}"].shape)
    for g, idx in _garment_groups(items).items():
        folds = crossfit_folds([str(items[i]["clip_id"]) for i in idx], cfg.model.base_crossfit)
        if folds.max() == 0:  # one clip: nothing to hold out
            log.warning("%s: one training clip of %s, so its network trains over the base fitted on that clip "
                        "(model.base_crossfit needs two or more)", modality, g)
        for f in range(int(folds.max()) + 1):
            held = [i for i, k in zip(idx, folds) if k == f]
            fit_on = [i for i, k in zip(idx, folds) if k != f] or held
            ridge = RidgeBase.from_config(cfg.model).for_modality(modality)
            _fit_group(ridge, ds, items, fit_on, g, modality, loose.get(g, False))
            body = torch.stack([items[i][f"body_{modality}"] for i in held]).float()
            hist = torch.stack([items[i][hkey] for i in held]).float() if ridge.uses_history() else None
            out[held] = ridge([g] * len(held), body, hist)
    return out


@torch.no_grad()
def _with_bases(net: TransferNet, ds: Dataset, modality: str, bases: torch.Tensor | None):
    """(template, body, target, mask, base) batches of ``ds``: the base is ``bases`` (N, V, 3, H, W), else the
    network's ridge or its template image."""
    keys = modality_keys(modality)
    dev = next(net.parameters()).device
    for s in range(0, len(ds), 32):  # type: ignore[arg-type]
        batch = collate([ds[i] for i in range(s, min(s + 32, len(ds)))])  # type: ignore[arg-type]
        tmpl, body, tgt, mask = _to(batch, keys, dev)
        if bases is not None:
            base = bases[s:s + tmpl.shape[0]].to(dev)
        elif net.ridge is not None:
            base = net.ridge(batch["template"], body, _history(batch, modality, dev))
        else:
            base = tmpl
        yield tmpl, body, tgt, mask, base


def training_scales(net: TransferNet, ds: Dataset, modality: str,
                    bases: torch.Tensor | None) -> tuple[float, torch.Tensor]:
    """One pass over ``ds`` (the base as in :func:`_with_bases`): the RMS of target - base (the residual scale)
    and the (2,) RMS of body - template and base - template (the pixel path's ``offset_scale``, floored at 1e-6),
    over the garment pixels, in image units."""
    sq = torch.zeros(3, dtype=torch.float64)
    cnt = 0.0
    for tmpl, body, tgt, mask, base in _with_bases(net, ds, modality, bases):
        for j, (x, ref) in enumerate(((tgt, base), (body, tmpl), (base, tmpl))):
            sq[j] += float(((x - ref) * mask).pow(2).sum())
        cnt += float(mask.expand_as(tmpl).sum())
    rms = (sq / max(cnt, 1e-12)).sqrt()
    return float(rms[0]), rms[1:].clamp_min(1e-6).float()


def residual_rms(net: TransferNet, ds: Dataset, modality: str, bases: torch.Tensor | None) -> float:
    """RMS of target - base over the garment pixels of every item of ``ds`` (see :func:`training_scales`)."""
    return training_scales(net, ds, modality, bases)[0]


def offset_rms(net: TransferNet, ds: Dataset, modality: str, bases: torch.Tensor | None) -> torch.Tensor:
    """(2,) RMS of body - template and base - template over the garment pixels of every item of ``ds``
    (see :func:`training_scales`)."""
    return training_scales(net, ds, modality, bases)[1]


def _build(cfg: TrainConfig, modality: str, ckdir: Path, device: torch.device, resuming: bool):
    """The network, its trainable parameters, the optimiser and the state, restored from ``ckdir`` when
    ``resuming``."""
    torch.manual_seed(cfg.seed * 7919 + _MODALITY_SEED[modality])
    net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=not resuming).to(device)
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.optim.lr, betas=tuple(cfg.optim.betas),
                           weight_decay=cfg.optim.weight_decay)
    state: dict = {"step": 0, "modality": modality, "history": [], "finished": False}
    if resuming:
        tensors, optim_state, state = load_checkpoint(ckdir)
        load_weights_into(net, tensors, ckdir / "model.safetensors")
        try:
            opt.load_state_dict(optim_state["optimizer"])
        except (ValueError, KeyError) as e:
            raise SkinfreeError(f"{ckdir / 'optim.pt'} does not fit this network ({e})") from None
        _set_rng_state(optim_state["rng"], device)
        net.to(device)
    return net, params, opt, state


def _prepare_data(cfg: TrainConfig, net: TransferNet, modality: str, train_ds: Dataset, val_ds: Dataset | None,
                  resuming: bool, talk: bool) -> tuple[Dataset, Dataset | None]:
    """Cache the datasets, fit the ridge base, and wrap the training frames with their cross-fitted bases
    (``model.base_crossfit``); sets the residual scale (``model.residual_scale: auto``) on a fresh network."""
    check_item(train_ds[0], modality, cfg.render.image_size)
    if cfg.data.cache:
        train_ds = CachedModality(train_ds, modality)
        if cfg.data.num_workers > 0:
            train_ds.prefill(cfg.data.num_workers)
        if val_ds is not None:
            val_ds = CachedModality(val_ds, modality)
    if net.ridge is not None and not resuming:
        fit_ridge_base(net, train_ds, modality, not talk)
    bases = crossfit_bases(cfg, train_ds, modality) if net.ridge is not None and cfg.model.base_crossfit else None
    auto = cfg.model.residual_scale == "auto"
    if (auto or net.decoder.skip is not None) and not resuming:
        residual, offsets = training_scales(net, train_ds, modality, bases)
        if auto:
            net.residual_scale.fill_(residual)
            if talk:
                log.info("%s: residual scale %.5f (RMS of the training residual)", modality, residual)
        if net.decoder.skip is not None:
            net.offset_scale.copy_(offsets)
    return (train_ds if bases is None else _WithBase(train_ds, bases)), val_ds


@dataclass
class _Loop:
    """What the training loop's checkpoints, validation and logs share."""

    cfg: TrainConfig
    modality: str
    net: TransferNet
    opt: torch.optim.Optimizer
    state: dict
    ckdir: Path
    dist: DistInfo
    val_ds: Dataset | None
    writer: object | None
    t0: float = 0.0
    elapsed0: float = 0.0

    def save(self, step: int) -> None:
        self.state.update(step=step, finished=step >= self.cfg.iterations, world_size=self.dist.world,
                          samples_seen=step * self.cfg.batch_size,
                          elapsed_s=self.elapsed0 + time.monotonic() - self.t0)
        if self.dist.is_main:
            save_checkpoint(self.ckdir, self.net.state_dict(),
                            {"optimizer": self.opt.state_dict(), "rng": _rng_state(self.dist.device)}, self.state,
                            metadata={"modality": self.modality})
        _barrier(self.dist)

    def validate(self, step: int) -> None:
        if self.val_ds is None:
            return
        res = evaluate_network(self.net, self.val_ds, self.modality, max(1, self.cfg.batch_size // self.dist.world),
                               self.dist.device, self.dist)
        res["step"] = step
        self.state["history"].append(res)
        if self.writer is not None:
            w = self.writer
            w.add_scalar("val/masked_l1", res["mae"], step)  # type: ignore[attr-defined]
            w.add_scalar("val/copy_template_masked_l1", res["baseline_mae"], step)  # type: ignore[attr-defined]
            w.add_scalar("val/loss", res["loss"], step)  # type: ignore[attr-defined]
            w.add_scalar("val/base_masked_l1", res["base_mae"], step)  # type: ignore[attr-defined]
            log.info("%s: step %d: held-out masked L1 %.5f (its base alone %.5f, ratio %.3f; copying the template "
                     "%.5f)", self.modality, step, res["mae"], res["base_mae"], res["mae"] / max(res["base_mae"], 1e-12),
                     res["baseline_mae"])

    def log_train(self, step: int, lr: float, avg: float, rate: float, bar) -> None:
        if self.writer is not None:
            for k, v in (("train/loss", avg), ("train/lr", lr), ("train/samples_per_s", rate)):
                self.writer.add_scalar(k, v, step)  # type: ignore[attr-defined]
        bar.set_postfix(loss=f"{avg:.4f}", fps=f"{rate:.1f}")

    def halt(self, step: int, stop: "_StopFlag") -> bool:
        """Save and say whether to stop, on a signal (raises :class:`TrainingInterrupted`) or on
        ``max_minutes``."""
        cfg = self.cfg
        out_of_time = cfg.max_minutes is not None and time.monotonic() - self.t0 > 60 * cfg.max_minutes
        if not (_all_sum(self.dist, [float(stop.requested or out_of_time)])[0] > 0 and step < cfg.iterations):
            return False
        hist = self.state["history"]
        if self.val_ds is not None and out_of_time and not stop.requested and (not hist or hist[-1]["step"] != step):
            self.validate(step)
        self.save(step)
        if stop.requested:
            raise TrainingInterrupted(f"{self.modality}: interrupted at step {step}; checkpoint saved "
                                      f"in {self.ckdir}, continue with --resume")
        if self.dist.is_main:
            log.info("%s: stopped after %.1f minutes at step %d (max_minutes)", self.modality, cfg.max_minutes, step)
        return True


def _step(cfg: TrainConfig, model, opt, params: list, batch: dict, modality: str, lr: float,
          device: torch.device, step: int) -> float:
    """One optimiser step on ``batch``; returns its loss (refuses a non-finite one)."""
    tmpl, body, tgt, mask = _to(batch, modality_keys(modality), device)
    for g in opt.param_groups:
        g["lr"] = lr
    with _autocast(cfg, device):
        pred = predict_views(model, tmpl, body, names=batch.get("template"), history=_history(batch, modality, device),
                             base=batch["base"].to(device) if "base" in batch else None)
    loss = masked_l1(pred.float(), tgt, mask).mean()
    opt.zero_grad(set_to_none=True)
    loss.backward()
    if cfg.optim.grad_clip > 0:
        torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
    opt.step()
    loss_v = float(loss.detach())
    if not math.isfinite(loss_v):
        raise SkinfreeError(f"{modality}: training diverged (loss {loss_v}) at step {step + 1}; lower optim.lr")
    return loss_v


def train_network(cfg: TrainConfig, modality: str, train_ds: Dataset, val_ds: Dataset | None,
                  run_dir: Path, dist: DistInfo, resume: bool = False, quiet: bool = False,
                  on_step: Callable[[int], None] | None = None) -> dict:
    """Train one modality's network into ``run_dir / modality``; returns its final ``state.json``.

    ``on_step(step)`` is called after each optimiser step (tests use it to simulate a crash).
    """
    from torch.nn.parallel import DistributedDataParallel as DDP
    from torch.utils.tensorboard import SummaryWriter
    from tqdm.auto import tqdm

    ckdir, device = run_dir / modality, dist.device
    if cfg.batch_size % dist.world:
        raise SkinfreeError(f"batch_size {cfg.batch_size} is not divisible by the {dist.world} processes")
    resuming = resume and has_checkpoint(ckdir)
    net, params, opt, state = _build(cfg, modality, ckdir, device, resuming)
    step = int(state["step"])
    state["iterations"] = cfg.iterations
    if step >= cfg.iterations:
        if dist.is_main:
            log.info("%s: already trained for %d steps", modality, step)
        return state
    talk = dist.is_main and not quiet
    train_ds, val_ds = _prepare_data(cfg, net, modality, train_ds, val_ds, resuming, talk)
    model = DDP(net, device_ids=[device.index] if device.type == "cuda" else None) if dist.world > 1 else net
    sched = SampleSchedule(len(train_ds), cfg.batch_size, cfg.seed)  # type: ignore[arg-type]
    writer = SummaryWriter(str(run_dir / "tb" / modality), purge_step=step if step > 0 else None) \
        if dist.is_main else None
    if dist.is_main:
        log.info("%s: %d trainable of %d parameters, %d training frames%s, step %d of %d", modality,
                 net.num_parameters(True), net.num_parameters(), len(train_ds),  # type: ignore[arg-type]
                 f", {len(val_ds)} validation frames" if val_ds is not None else "",  # type: ignore[arg-type]
                 step, cfg.iterations)
    loop = _Loop(cfg, modality, net, opt, state, ckdir, dist, val_ds, writer,
                 time.monotonic(), float(state.get("elapsed_s", 0.0)))
    bar = tqdm(total=cfg.iterations, initial=step, desc=f"train {modality}", unit="step",
               disable=True if not talk else None, dynamic_ncols=True, mininterval=1.0)
    t_log, n_log, loss_acc = time.monotonic(), 0, 0.0
    net.train()
    try:
        with _StopFlag() as stop:
            for batch in _batches(cfg, train_ds, sched, step, dist):
                lr = lr_at(cfg, step)
                loss_acc += _step(cfg, model, opt, params, batch, modality, lr, device, step)
                step, n_log = step + 1, n_log + 1
                bar.update(1)
                if step % cfg.log_every == 0 or step == cfg.iterations:
                    avg = _all_sum(dist, [loss_acc / n_log])[0] / dist.world
                    loop.log_train(step, lr, avg, n_log * cfg.batch_size / max(time.monotonic() - t_log, 1e-9), bar)
                    t_log, n_log, loss_acc = time.monotonic(), 0, 0.0
                if on_step is not None:
                    on_step(step)
                if step % cfg.val_every == 0 or step == cfg.iterations:
                    loop.validate(step)
                if loop.halt(step, stop):
                    break
                if step % cfg.ckpt_every == 0 or step == cfg.iterations:
                    loop.save(step)
    finally:
        bar.close()
        if writer is not None:
            writer.flush()
            writer.close()
    return state


# --------------------------------------------------------------------------------------------------
# whole runs
def check_modality(modality: str) -> tuple[str, ...]:
    """The networks ``modality`` names: ``("pos",)``, ``("nrm",)`` or both; refuses anything else."""
    if modality == "both":
        return MODALITIES
    if modality not in MODALITIES:
        raise SkinfreeError(f"modality must be 'pos', 'nrm' or 'both', got {modality!r}")
    return (modality,)


def prepare_run(run_dir: str | os.PathLike, cfg: TrainConfig | None, resume: bool,
                overrides: Sequence[str] = ()) -> TrainConfig:
    """Decide the run's config: a new run saves ``cfg``; a resumed one keeps its saved config, where
    only the keys in ``RESUMABLE_KEYS`` may change (``cfg`` None: the saved config plus overrides)."""
    run = Path(run_dir)
    cfg_path = run / "config.json"
    existing = [m for m in MODALITIES if has_checkpoint(run / m)]
    if resume:
        if not cfg_path.exists():
            raise SkinfreeError(f"nothing to resume in {run} (no config.json)")
        saved = read_config(TrainConfig, cfg_path)
        if cfg is None:
            cfg = config_from_dict(TrainConfig, apply_overrides(config_to_dict(saved), list(overrides), TrainConfig))
        diffs = config_differences(saved, cfg)
        if diffs:
            raise SkinfreeError(f"cannot resume {run} with a different config: {', '.join(diffs[:5])} changed "
                                f"(only {', '.join(RESUMABLE_KEYS)} may)")
    else:
        if existing:
            raise SkinfreeError(f"{run} already holds a trained {'/'.join(existing)} network: pass --resume "
                                f"to continue it, or choose another --out")
        if cfg is None:
            cfg = TrainConfig()
    return cfg


def train(cfg: TrainConfig | None, train_ds: Dataset, val_ds: Dataset | None, out_dir: str | os.PathLike,
          modality: str = "both", resume: bool = False, quiet: bool = False,
          on_step: Callable[[str, int], None] | None = None) -> Path:
    """Train f_p and/or f_n on the given datasets into run folder ``out_dir``; returns it.

    Works alone or under ``torchrun`` (DistributedDataParallel). ``resume`` continues from the
    checkpoints in ``out_dir`` exactly (same weights as an uninterrupted run); ``cfg`` None resumes with
    the run's saved config. The frame datasets are used as given (see :mod:`skinfree.train.run` for the
    recipe that builds and caps them).
    """
    check_modality(modality)
    cfg = prepare_run(out_dir, cfg, resume)
    return train_prepared(cfg, train_ds, val_ds, out_dir, modality=modality, resume=resume, quiet=quiet,
                          on_step=on_step)


def train_prepared(cfg: TrainConfig, train_ds: Dataset, val_ds: Dataset | None, out_dir: str | os.PathLike,
                   modality: str = "both", resume: bool = False, quiet: bool = False,
                   on_step: Callable[[str, int], None] | None = None) -> Path:
    """:func:`train` with ``cfg`` already decided by :func:`prepare_run` (saved, then trained)."""
    run = Path(out_dir)
    mods = check_modality(modality)
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    dist = setup_distributed(cfg.device)
    try:
        if dist.is_main:
            run.mkdir(parents=True, exist_ok=True)
            save_config(cfg, run / "config.json")
        _barrier(dist)
        for m in mods:
            hook = (lambda s, m=m: on_step(m, s)) if on_step is not None else None
            train_network(cfg, m, train_ds, val_ds, run, dist, resume=resume, quiet=quiet, on_step=hook)
    finally:
        if dist.owns_group:
            tdist.destroy_process_group()
    return run


def ensure_logging() -> None:
    """Print the ``skinfree`` loggers' INFO lines when nothing else configured logging."""
    lg = logging.getLogger("skinfree")
    if not lg.handlers and not logging.getLogger().handlers:
        h = logging.StreamHandler()
        h.setFormatter(logging.Formatter("%(message)s"))
        lg.addHandler(h)
        lg.setLevel(logging.INFO)
