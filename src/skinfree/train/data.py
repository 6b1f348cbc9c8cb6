"""Samples for training: the frame-image dict contract, in-memory caching, a resumable sample order.

Any ``torch.utils.data.Dataset`` whose items are dicts with ``template_<m>``, ``body_<m>``,
``target_<m>`` (V, 3, H, W) float images in [0, 1], ``mask`` (V, 1, H, W) and ``template`` (str) can be
trained on: nothing assumes a single garment or body shape, each item carries its own images.
"""

from __future__ import annotations

import logging
import os
from typing import Any, Iterator, Sequence

import torch
from torch.utils.data import DataLoader, Dataset, Subset

from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.render.config import RenderConfig
from skinfree.render.image_dataset import FrameImageDataset

log = logging.getLogger("skinfree.train")

META_KEYS = ("template", "clip_id", "frame")


def modality_keys(modality: str) -> tuple[str, ...]:
    """The image keys one modality's network needs."""
    return (f"template_{modality}", f"body_{modality}", f"target_{modality}", "mask")


def history_key(modality: str) -> str:
    """The item key of the earlier frames' body images (``model.base_history``), (L, V, 3, H, W)."""
    return f"body_{modality}_history"


def collate(items: Sequence[dict]) -> dict:
    """Stack tensors along a new batch axis; other values (names, frame numbers) become lists."""
    if not items:
        raise SkinfreeError("empty batch")
    out: dict[str, Any] = {}
    for k in items[0]:
        vals = [it[k] for it in items]
        out[k] = torch.stack(vals) if torch.is_tensor(vals[0]) else list(vals)
    return out


def check_item(item: dict, modality: str, image_size: int) -> None:
    """Raise :class:`SkinfreeError` unless ``item`` carries this modality's images at ``image_size``."""
    for k in modality_keys(modality):
        if k not in item:
            raise SkinfreeError(f"dataset items lack {k!r} (have: {', '.join(sorted(item))})")
        x = item[k]
        if not torch.is_tensor(x) or x.ndim != 4:
            raise SkinfreeError(f"dataset item {k!r} must be a (V, C, H, W) tensor")
        if x.shape[-2:] != (image_size, image_size):
            raise SkinfreeError(f"dataset images are {x.shape[-2]}x{x.shape[-1]} but the network takes "
                                f"{image_size}x{image_size} (render.image_size)")


class CachedModality(Dataset):
    """Keeps one modality's tensors (and the names) of each item in memory after first access."""

    def __init__(self, base: Dataset, modality: str) -> None:
        self.base = base
        self.keys = (*modality_keys(modality), history_key(modality))
        self._cache: dict[int, dict] = {}

    def __len__(self) -> int:
        return len(self.base)  # type: ignore[arg-type]

    def _slim(self, item: dict) -> dict:
        return {k: item[k] for k in (*self.keys, *META_KEYS) if k in item}

    def __getitem__(self, i: int) -> dict:
        hit = self._cache.get(i)
        if hit is None:
            hit = self._cache[i] = self._slim(self.base[i])
        return hit

    def prefill(self, num_workers: int = 0) -> None:
        """Load every item once (optionally with worker processes)."""
        todo = [i for i in range(len(self)) if i not in self._cache]
        if not todo:
            return
        if num_workers <= 0:
            for i in todo:
                self[i]
            return
        loader = DataLoader(Subset(self.base, todo), batch_size=None, num_workers=num_workers,
                            collate_fn=self._slim)
        for i, item in zip(todo, loader):
            self._cache[i] = item


def evenly_spaced(ds: Dataset, max_items: int | None) -> Dataset:
    """At most ``max_items`` items spread evenly over ``ds`` (deterministic)."""
    n = len(ds)  # type: ignore[arg-type]
    if max_items is None or n <= max_items:
        return ds
    if max_items < 1:
        raise SkinfreeError("max_frames must be >= 1")
    idx = sorted({int(round(i * (n - 1) / max(1, max_items - 1))) for i in range(max_items)})
    return Subset(ds, idx)


class SampleSchedule:
    """Which dataset indices each global step trains on: a pure function of (seed, step).

    Epochs are consecutive random permutations (epoch e from seed and e); global step t takes
    positions [t*B, (t+1)*B) of their concatenation, so batches may straddle epochs. A resumed run,
    or one split over several processes, sees exactly the samples of an uninterrupted single run.
    """

    def __init__(self, num_items: int, global_batch: int, seed: int) -> None:
        if num_items < 1:
            raise SkinfreeError("the training set is empty")
        self.n, self.b, self.seed = num_items, global_batch, seed
        self._perms: dict[int, torch.Tensor] = {}

    def _perm(self, epoch: int) -> torch.Tensor:
        p = self._perms.get(epoch)
        if p is None:
            g = torch.Generator().manual_seed(self.seed * 1_000_003 + epoch)
            p = torch.randperm(self.n, generator=g)
            self._perms = {epoch: p, **{e: q for e, q in self._perms.items() if e >= epoch - 1}}
        return p

    def global_batch(self, step: int) -> list[int]:
        out = []
        for pos in range(step * self.b, (step + 1) * self.b):
            e, i = divmod(pos, self.n)
            out.append(int(self._perm(e)[i]))
        return out

    def local_batch(self, step: int, rank: int, world: int) -> list[int]:
        """This process's share of step ``step``'s global batch."""
        g = self.global_batch(step)
        k = len(g) // world
        return g[rank * k:(rank + 1) * k]

    def batches(self, start: int, stop: int, rank: int = 0, world: int = 1) -> Iterator[list[int]]:
        for t in range(start, stop):
            yield self.local_batch(t, rank, world)


def build_frame_datasets(data_dir: str | os.PathLike, render: RenderConfig, val_split: str | None,
                         templates: list[str] | None = None, history: Sequence[int] = ()
                         ) -> tuple[Dataset, Dataset | None]:
    """Training (split ``train``) and validation datasets of frames rendered as ``render`` asks from a dataset
    folder, restricted to the garments ``templates`` (None: all); ``history``: lags of the earlier body images
    each item also holds (``model.base_history``)."""
    framing = {"fov_deg": render.fov_deg, "margin": render.margin, "history": history}
    ds = GarmentDataset(data_dir)
    if templates is not None:
        unknown = sorted(set(templates) - set(ds.template_names))
        if unknown or not templates:
            raise SkinfreeError(f"data.templates names {unknown or 'no garment'}; dataset {data_dir} has "
                                f"{', '.join(ds.template_names)}")
    train = FrameImageDataset(ds, "train", render.image_size, templates=templates, **framing)
    if len(train) == 0:
        raise SkinfreeError(f"dataset {data_dir} has no finished training clips")
    val = None
    if val_split == "val" and not ds.clip_ids(split="val"):
        log.warning("dataset %s has no validation clips (made before the split existed): training without "
                    "validation; simulate some with `skinfree data generate --val-motion`", data_dir)
    elif val_split:
        val = FrameImageDataset(ds, val_split, render.image_size, templates=templates, **framing)
        if len(val) == 0:
            raise SkinfreeError(f"dataset {data_dir} has no finished {val_split!r} clips to validate on "
                                f"(set data.val_split=null to train without validation)")
    return train, val
