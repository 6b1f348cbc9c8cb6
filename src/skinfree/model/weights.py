"""Reading pretrained encoder weights from a local file.

Accepted layouts (``.pth``/``.pt`` pickles of tensors, or ``.safetensors``):

* timm's: a flat state dict of the timm model (``cls_token``, ``pos_embed``, ``blocks.0.attn.qkv.weight``,
  ... possibly with a classifier ``head.*``), optionally under ``model``/``state_dict``;
* DINO's: the released backbone file (``dino_deitsmall16_pretrain.pth``, flat, same key names) or a
  training checkpoint with ``teacher``/``student`` entries whose keys carry ``backbone.`` /
  ``module.backbone.`` prefixes beside the DINO projection head (``head.*``, dropped).
* ResNet-50: timm's or torchvision's ImageNet layout (``conv1``, ``bn1``, ``layer1``... ``fc``).

Position embeddings trained at another image size (DINO: 224 px, 14x14 patches) are resampled
(bicubic) to the model's token grid. Anything else that does not fit is a one-line SkinfreeError.
"""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import torch
from torch import nn

from skinfree.errors import SkinfreeError

_WRAPPERS = ("teacher", "model", "state_dict", "student", "module")
_PREFIXES = ("module.", "backbone.", "_orig_mod.", "encoder.", "vit.")


def read_state_dict(path: str | os.PathLike) -> dict[str, torch.Tensor]:
    """Tensors of a weights file, unwrapped from DINO/timm checkpoint containers and key prefixes."""
    path = Path(path)
    if not path.is_file():
        raise SkinfreeError(f"weights file {path} does not exist")
    try:
        if path.suffix == ".safetensors":
            from safetensors.torch import load_file

            obj = load_file(str(path), device="cpu")
        else:
            with torch.serialization.safe_globals([argparse.Namespace]):
                obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # corrupt zip, truncated file, pickle of arbitrary objects...
        msg = str(e).splitlines()[0] if str(e) else type(e).__name__
        raise SkinfreeError(f"cannot read weights file {path}: {msg[:200]}") from None
    for _ in range(3):  # DINO: {"teacher": {...}}; some tools nest once more
        if isinstance(obj, dict) and not any(isinstance(v, torch.Tensor) for v in obj.values()):
            inner = next((obj[k] for k in _WRAPPERS if isinstance(obj.get(k), dict)), None)
            if inner is None:
                break
            obj = inner
    if not isinstance(obj, dict):
        raise SkinfreeError(f"weights file {path} holds no state dict")
    sd = {str(k): v for k, v in obj.items() if isinstance(v, torch.Tensor)}
    if not sd:
        raise SkinfreeError(f"weights file {path} holds no tensors")
    changed = True
    while changed:
        changed = False
        for pre in _PREFIXES:
            hits = [k for k in sd if k.startswith(pre)]
            if hits and (len(hits) == len(sd) or pre == "backbone."):
                # DINO checkpoints keep the projection head beside ``backbone.``: keep the backbone only.
                sd = {k[len(pre):]: sd[k] for k in hits}
                changed = True
    return sd


def _check_and_load(module: nn.Module, sd: dict[str, torch.Tensor], path: Path,
                    allowed_missing: tuple[str, ...] = ()) -> None:
    own = module.state_dict()
    missing = [k for k in own if k not in sd and not k.startswith(allowed_missing)]
    unexpected = [k for k in sd if k not in own]
    if missing:
        more = f" and {len(missing) - 3} more" if len(missing) > 3 else ""
        raise SkinfreeError(f"weights file {path} does not fit this encoder: missing "
                            f"{', '.join(missing[:3])}{more} (wrong architecture?)")
    if unexpected:
        more = f" and {len(unexpected) - 3} more" if len(unexpected) > 3 else ""
        raise SkinfreeError(f"weights file {path} does not fit this encoder: unexpected "
                            f"{', '.join(unexpected[:3])}{more} (wrong architecture?)")
    for k, v in sd.items():
        if tuple(v.shape) != tuple(own[k].shape):
            raise SkinfreeError(f"weights file {path} does not fit this encoder: {k} has shape "
                                f"{tuple(v.shape)}, the model needs {tuple(own[k].shape)} (wrong architecture?)")
    merged = dict(own)
    merged.update({k: v.to(own[k].dtype) for k, v in sd.items()})
    module.load_state_dict(merged, strict=True)


def load_vit_weights(vit: nn.Module, grid: int, path: str | os.PathLike) -> None:
    """Load a pretrained file into timm's ``VisionTransformer`` ``vit`` (in place), resampling its position
    embeddings to a ``grid`` x ``grid`` token grid where they were trained at another size."""
    path = Path(path)
    sd = read_state_dict(path)
    sd = {k: v for k, v in sd.items() if not k.startswith(("head.", "fc_norm.", "head_drop."))
          or k in vit.state_dict()}
    pe = sd.get("pos_embed")
    if pe is not None and pe.ndim == 3 and pe.shape[1] != vit.pos_embed.shape[1]:
        n_old = pe.shape[1] - vit.num_prefix_tokens
        side = int(round(n_old ** 0.5))
        if side * side != n_old or pe.shape[2] != vit.pos_embed.shape[2]:
            raise SkinfreeError(f"weights file {path}: pos_embed of shape {tuple(pe.shape)} cannot be "
                                f"resampled to {tuple(vit.pos_embed.shape)}")
        from timm.layers import resample_abs_pos_embed

        sd["pos_embed"] = resample_abs_pos_embed(pe, new_size=[grid, grid],
                                                 old_size=[side, side],
                                                 num_prefix_tokens=vit.num_prefix_tokens)
    _check_and_load(vit, sd, path)


def load_resnet_weights(encoder: nn.Module, path: str | os.PathLike) -> None:
    """Load a timm / torchvision ResNet-50 file into the ResNet encoder ``encoder`` (stem + layers 1-3)."""
    path = Path(path)
    sd = read_state_dict(path)
    ren = {"conv1.": "stem.0.", "bn1.": "stem.1."}
    out = {}
    for k, v in sd.items():
        if k.startswith(("fc.", "layer4.")):
            continue
        for a, b in ren.items():
            if k.startswith(a):
                k = b + k[len(a):]
                break
        out[k] = v
    _check_and_load(encoder, out, path, allowed_missing=("proj.",))
