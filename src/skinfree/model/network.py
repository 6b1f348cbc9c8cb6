"""The image transfer network (paper §3.2): f_p for positions and f_n for normals share this design.

``TransferNet(template, body)`` maps one view's template image and posed-body image, each (N, 3, H, W)
in [0, 1], to the predicted posed-garment image (N, 3, H, W): encoder -> pose-conditioned refinement ->
decoder, whose output is added to the template image. Views are folded into N by the caller; the same
weights serve the front and back views.
"""

from __future__ import annotations

import torch
from torch import nn

from skinfree.errors import SkinfreeError
from skinfree.model.config import ModelConfig
from skinfree.model.decoder import Decoder
from skinfree.model.encoder import Encoder, build_encoder
from skinfree.model.linear_base import RidgeBase
from skinfree.model.refine import Refiner

MODALITIES = ("pos", "nrm")


class TransferNet(nn.Module):
    """One modality's transfer network.

    Args:
        cfg: architecture.
        image_size: the square image side it accepts, pixels (``render.image_size`` of the run).
        load_pretrained: load ``cfg.encoder.weights`` (False when weights come from a checkpoint).
    """

    def __init__(self, cfg: ModelConfig, image_size: int, load_pretrained: bool = True) -> None:
        super().__init__()
        cfg.validate()
        cfg.check_image_size(image_size)
        self.cfg = cfg
        self.image_size = int(image_size)
        self.encoder: Encoder = build_encoder(cfg.encoder, self.image_size, load_pretrained)
        self.body_encoder: Encoder | None = (build_encoder(cfg.encoder, self.image_size, load_pretrained)
                                             if cfg.separate_body_encoder else None)
        dim, grid, stride = self.encoder.dim, self.encoder.grid, self.encoder.stride
        self.grid = grid
        if stride & (stride - 1):
            raise SkinfreeError(f"the decoder upsamples by powers of two; encoder stride {stride} is not one")
        self.refine = Refiner(dim, cfg.refine.num_blocks, cfg.refine.num_heads, cfg.refine.mlp_ratio,
                              cfg.refine.body_attention, grid if cfg.refine.cross_pos else 0)
        # the pixel path sees template, body and base, and the body's and base's offsets from the template in
        # units of their training RMS: raw, a frame's offsets are a few per cent of the image's values and the
        # network learns little beyond the mean residual
        self.decoder = Decoder(dim, grid, stride, cfg.decoder, skip_in=15)
        self.ridge: RidgeBase | None = RidgeBase.from_config(cfg) if cfg.base == "ridge" else None
        # "auto" is set from the training residual before training (train.trainer); saved with the weights
        scale = 1.0 if cfg.residual_scale == "auto" else float(cfg.residual_scale)
        self.register_buffer("residual_scale", torch.tensor(scale))
        # RMS of body - template and base - template over the training garment pixels (set by train.trainer)
        self.register_buffer("offset_scale", torch.ones(2))

    def check_images(self, x: torch.Tensor, name: str) -> None:
        """Raise :class:`SkinfreeError` unless ``x`` is (N, 3, S, S) with S the network's image size."""
        if x.ndim != 4 or x.shape[1] != 3:
            raise SkinfreeError(f"{name} images must be (N, 3, H, W), got shape {tuple(x.shape)}")
        if x.shape[-2:] != (self.image_size, self.image_size):
            raise SkinfreeError(f"{name} images are {x.shape[-2]}x{x.shape[-1]} but this network takes "
                                f"{self.image_size}x{self.image_size} (render.image_size)")

    def encode_garment(self, template: torch.Tensor) -> torch.Tensor:
        """Template images (N, 3, H, W) -> garment tokens (N, M, D). Constant per garment and view:
        at inference compute once and pass to :meth:`forward` as ``garment_tokens``."""
        self.check_images(template, "template")
        return self.encoder(template)

    def encode_body(self, body: torch.Tensor) -> torch.Tensor:
        """Posed-body images (N, 3, H, W) -> body tokens (N, M, D)."""
        self.check_images(body, "body")
        enc = self.body_encoder if self.body_encoder is not None else self.encoder
        return enc(body)

    def forward(self, template: torch.Tensor, body: torch.Tensor, garment_tokens: torch.Tensor | None = None,
                template_groups: tuple[torch.Tensor, torch.Tensor] | None = None,
                base: torch.Tensor | None = None) -> torch.Tensor:
        """Predicted posed-garment image (N, 3, H, W) = base + decoder(refine(garment, body)), the base being
        the template image (the paper) or ``base`` (N, 3, H, W) (the ridge base of :func:`predict_views`).

        Args:
            template: (N, 3, H, W) template image of this modality, in [0, 1].
            body: (N, 3, H, W) posed-body image of this modality, same views and cameras.
            garment_tokens: optional cached :meth:`encode_garment` output for ``template``, (N, M, D).
            template_groups: optional ``(first (U,), inverse (N,))``: ``template`` holds only U distinct
                images, ``template[first[u]]``, and row n equals ``template[first[inverse[n]]]``; the
                garment is then encoded U times instead of N (same result and gradients).
        """
        self.check_images(template, "template")
        if body.shape[0] != template.shape[0]:
            raise SkinfreeError(f"{body.shape[0]} body images for {template.shape[0]} template images")
        if garment_tokens is None:
            if template_groups is not None:
                first, inverse = template_groups
                garment_tokens = self.encode_garment(template[first])[inverse]
            else:
                garment_tokens = self.encode_garment(template)
        b = self.encode_body(body)
        g = self.refine(garment_tokens, b)
        base = template if base is None else base
        pixels = self.pixel_inputs(template, body, base) if self.decoder.skip is not None else None
        return base + self.residual_scale * self.decoder(g, pixels)

    def pixel_inputs(self, template: torch.Tensor, body: torch.Tensor, base: torch.Tensor) -> torch.Tensor:
        """The decoder's pixel path input (N, 15, H, W): the three (N, 3, H, W) images and the body's and base's
        offsets from the template divided by :attr:`offset_scale`."""
        s = self.offset_scale
        return torch.cat([template, body, base, (body - template) / s[0], (base - template) / s[1]], 1)

    def num_parameters(self, trainable_only: bool = False) -> int:
        return sum(p.numel() for p in self.parameters() if p.requires_grad or not trainable_only)


def fold_views(x: torch.Tensor) -> torch.Tensor:
    """(B, V, C, H, W) -> (B*V, C, H, W)."""
    return x.reshape(x.shape[0] * x.shape[1], *x.shape[2:])


def unfold_views(x: torch.Tensor, views: int) -> torch.Tensor:
    """(B*V, C, H, W) -> (B, V, C, H, W)."""
    return x.reshape(x.shape[0] // views, views, *x.shape[1:])


def template_groups(template: torch.Tensor, names: list[str] | None) -> tuple[torch.Tensor, torch.Tensor] | None:
    """Group the folded views of a (B, V, 3, H, W) template batch by (garment name, view).

    Returns ``(first, inverse)`` for :meth:`TransferNet.forward`, or None when ``names`` is missing or
    frames sharing a name do not share identical template images.
    """
    if names is None or len(names) != template.shape[0]:
        return None
    views = template.shape[1]
    keys: dict[tuple[str, int], int] = {}
    first, inverse = [], []
    for b, name in enumerate(names):
        for v in range(views):
            k = (str(name), v)
            if k not in keys:
                keys[k] = len(first)
                first.append(b * views + v)
            inverse.append(keys[k])
    if len(first) == len(inverse):
        return None
    f = torch.tensor(first, device=template.device)
    inv = torch.tensor(inverse, device=template.device)
    flat = fold_views(template)
    if not torch.equal(flat, flat[f][inv]):
        return None
    return f, inv


def predict_views(net: nn.Module, template: torch.Tensor, body: torch.Tensor,
                  garment_tokens: torch.Tensor | None = None, names: list[str] | None = None,
                  history: torch.Tensor | None = None, base: torch.Tensor | None = None) -> torch.Tensor:
    """Run ``net`` on multi-view batches: template/body (B, V, 3, H, W) -> prediction (B, V, 3, H, W).

    ``garment_tokens`` may be (V, M, D) (one garment, cached) and is then repeated over the batch;
    ``names`` (B garment names) lets frames of one garment share one template encoding; a network with a
    ridge base needs them (its base is per garment). ``history`` (B, L, V, 3, H, W): the body images of
    earlier frames a base fitted with ``model.base_history`` takes. ``base`` (B, V, 3, H, W): the base images
    to add the residual to instead of the network's own ridge (training over cross-fitted bases).
    """
    if template.ndim != 5 or body.ndim != 5:
        raise SkinfreeError(f"expected (B, V, 3, H, W) images, got {tuple(template.shape)} and {tuple(body.shape)}")
    bsz, views = template.shape[:2]
    groups = None
    if garment_tokens is not None and garment_tokens.shape[0] == views and bsz > 1:
        garment_tokens = garment_tokens.unsqueeze(0).expand(bsz, *garment_tokens.shape).reshape(
            bsz * views, *garment_tokens.shape[1:])
    elif garment_tokens is None:
        groups = template_groups(template, names)
    ridge = getattr(getattr(net, "module", net), "ridge", None)
    if base is not None:
        base = fold_views(base)
    elif ridge is not None:
        if names is None or len(names) != bsz:
            raise SkinfreeError("a network with a ridge base needs the garment name of every frame")
        base = fold_views(ridge(names, body, history))
    out = net(fold_views(template), fold_views(body), garment_tokens, groups, base)
    return unfold_views(out, views)
