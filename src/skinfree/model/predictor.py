"""Image-level inference with trained transfer networks (body images -> garment images); garment-template
features are computed once per garment. Loading a run folder is :func:`skinfree.train.checkpoint.load_run`."""

from __future__ import annotations

import contextlib
import logging
from typing import Any

import torch

from skinfree.errors import SkinfreeError
from skinfree.model.network import TransferNet, fold_views, unfold_views

log = logging.getLogger(__name__)
_bf16_checked = False  # once per process: the training loop asks every step


def native_bf16(device: str | torch.device = "cpu") -> bool:
    """Whether bf16 matmuls run natively on ``device`` (a CPU needs AVX512-BF16 or AMX; GPUs: True)."""
    if torch.device(device).type != "cpu":
        return True
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def warn_if_emulated_bf16(device: str | torch.device, what: str) -> None:
    """Warn once per process that bf16 is emulated here: on an AVX2-only CPU (AMD EPYC, one thread) the CPU
    config's networks ran 13x slower in bf16 than in fp32 (benchmarks/bench_bf16.py)."""
    global _bf16_checked
    if _bf16_checked:
        return
    _bf16_checked = True
    if not native_bf16(device):
        log.warning("%s in bf16, but this CPU has no native bf16 (AVX512-BF16 or AMX): it is emulated and runs "
                    "many times slower than fp32; use fp32 here", what)


class TransferPredictor:
    """Maps batches of posed-body images to predicted garment images with f_p and/or f_n.

    The template images of a garment never change, so their encoder tokens are cached under the
    garment's name (re-encoded only if different images arrive under the same name).

    Args:
        models: ``{"pos": TransferNet, "nrm": TransferNet}`` (either may be missing).
        config: the run's config (kept for callers: image size, views...).
        device: where the networks run.
        precision: ``fp32``, or ``bf16``: the networks run under bfloat16 autocast, while the ridge base and
            the sum base + residual stay in fp32 (bf16's 8 bits would put millimetres of error into positions).
        base_only: predict each network's base alone (its ridge, or the template image), without the
            network's residual: what the learned part adds is the difference.
    """

    PRECISIONS = ("fp32", "bf16")

    def __init__(self, models: dict[str, TransferNet], config: Any = None, device: str | torch.device = "cpu",
                 precision: str = "fp32", base_only: bool = False) -> None:
        if not models:
            raise SkinfreeError("a TransferPredictor needs at least one network")
        self.base_only = bool(base_only)
        if precision not in self.PRECISIONS:
            raise SkinfreeError(f"unknown precision {precision!r} (known: {', '.join(self.PRECISIONS)})")
        self.precision = precision
        self.device = torch.device(device)
        if precision == "bf16":
            warn_if_emulated_bf16(self.device, "the networks run")
        self.models = {m: net.to(self.device).eval() for m, net in models.items()}
        self.config = config
        self._cache: dict[tuple[str, str], tuple[torch.Tensor, torch.Tensor]] = {}

    @property
    def modalities(self) -> tuple[str, ...]:
        return tuple(self.models)

    @property
    def image_size(self) -> int:
        return next(iter(self.models.values())).image_size

    def _autocast(self):
        if self.precision == "bf16":
            return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16)
        return contextlib.nullcontext()

    def _net(self, modality: str) -> TransferNet:
        if modality not in self.models:
            raise SkinfreeError(f"this run has no trained {modality!r} network (has: {', '.join(self.models)})")
        return self.models[modality]

    @torch.no_grad()
    def garment_tokens(self, template: str, modality: str, images: torch.Tensor) -> torch.Tensor:
        """Cached encoder tokens (V, M, D) of garment ``template``'s (V, 3, H, W) template images."""
        net = self._net(modality)
        if images.ndim != 4:
            raise SkinfreeError(f"template images must be (V, 3, H, W), got {tuple(images.shape)}")
        images = images.to(self.device, torch.float32)
        hit = self._cache.get((template, modality))
        if hit is not None and hit[0].shape == images.shape and torch.equal(hit[0], images):
            return hit[1]
        with self._autocast():
            tok = net.encode_garment(images)
        self._cache[(template, modality)] = (images.clone(), tok)
        return tok

    @torch.no_grad()
    def predict(self, template: str, template_images: dict[str, torch.Tensor],
                body_images: dict[str, torch.Tensor], history: dict[str, torch.Tensor] | None = None
                ) -> dict[str, torch.Tensor]:
        """Predicted posed-garment images of one garment for a batch of frames.

        Args:
            template: the garment's name (cache key).
            template_images: modality -> (V, 3, H, W) template images in [0, 1].
            body_images: modality -> (B, V, 3, H, W) posed-body images in [0, 1].
            history: modality -> (B, L, V, 3, H, W) the body images :meth:`lags` frames before each frame,
                for a network whose base takes them.

        Returns:
            modality -> (B, V, 3, H, W) predicted images, for each modality in ``body_images``.
        """
        out = {}
        for m, body in body_images.items():
            net = self._net(m)
            if m not in template_images:
                raise SkinfreeError(f"no {m!r} template images given for garment {template!r}")
            if body.ndim != 5:
                raise SkinfreeError(f"body images must be (B, V, 3, H, W), got {tuple(body.shape)}")
            tmpl = template_images[m].to(self.device, torch.float32)
            tok = self.garment_tokens(template, m, tmpl)
            bsz, views = body.shape[:2]
            if tmpl.shape[0] != views:
                raise SkinfreeError(f"{tmpl.shape[0]} template views but {views} body views")
            t_b = tmpl.unsqueeze(0).expand(bsz, *tmpl.shape)
            tok_b = tok.unsqueeze(0).expand(bsz, *tok.shape).reshape(bsz * views, *tok.shape[1:])
            body = body.to(self.device, torch.float32)
            hist = (history or {}).get(m)
            hist = None if hist is None else hist.to(self.device, torch.float32)
            base = None if net.ridge is None else fold_views(net.ridge([template] * bsz, body, hist))
            if self.base_only:
                out[m] = unfold_views(fold_views(t_b) if base is None else base, views)
                continue
            with self._autocast():  # base + residual: an fp32 base plus a bf16 residual adds in fp32
                pred = net(fold_views(t_b), fold_views(body), tok_b, None, base)
            out[m] = unfold_views(pred.float(), views)
        return out

    @torch.no_grad()
    def predict_batch(self, batch: dict) -> dict[str, torch.Tensor]:
        """Predictions for a collated batch of frame-image dicts (``template`` a list of names,
        ``template_<m>`` and ``body_<m>`` (B, V, 3, H, W)); garments may differ between frames."""
        names = batch["template"]
        names = [names] * batch[f"body_{self.modalities[0]}"].shape[0] if isinstance(names, str) else list(names)
        out: dict[str, torch.Tensor] = {}
        for m in self.modalities:
            if f"body_{m}" not in batch:
                continue
            body, tmpl = batch[f"body_{m}"], batch[f"template_{m}"]
            res = torch.empty(body.shape, dtype=torch.float32, device=self.device)
            hist = batch.get(f"body_{m}_history")
            for name in dict.fromkeys(names):
                idx = torch.tensor([i for i, n in enumerate(names) if n == name])
                pred = self.predict(name, {m: tmpl[int(idx[0])]}, {m: body[idx]},
                                    None if hist is None else {m: hist[idx]})[m]
                res[idx.to(self.device)] = pred
            out[m] = res
        return out

    def lags(self, template: str, modality: str = "pos") -> tuple[int, ...]:
        """The lags, in frames, of the earlier body images this modality's network takes for ``template``."""
        net = self._net(modality)
        return () if net.ridge is None or not net.ridge.has(template) else net.ridge.lags(template)

    def clear_cache(self) -> None:
        """Forget the cached garment tokens."""
        self._cache.clear()
