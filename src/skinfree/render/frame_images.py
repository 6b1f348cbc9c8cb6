"""Look at the images of one frame (``skinfree render DATASET --clip NAME --frame K --out DIR``).

Writes the eight images that change from frame to frame — posed body and ground-truth garment, positions
and normals, front and back — as PNGs, plus ``contact_sheet.png``: a grid with one row per view and the
columns template position, template normal (the constant network inputs), body position, body normal,
target position, target normal.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import torch

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path
from skinfree.render.cameras import IMAGE_SIZE
from skinfree.render.image_dataset import RenderCache

# Written per frame: (item key, file stem). Template images are constant per template: contact sheet only.
FRAME_IMAGES = ("body_pos", "body_nrm", "target_pos", "target_nrm")
SHEET_COLUMNS = ("template_pos", "template_nrm", "body_pos", "body_nrm", "target_pos", "target_nrm")


def to_uint8(img: torch.Tensor, mask: torch.Tensor | None = None) -> np.ndarray:
    """(3, H, W) RGB in [0, 1] -> (H, W, 3) uint8 (clipped; background stays black)."""
    x = img.detach().float().clamp(0, 1)
    if mask is not None:
        x = x * mask
    return (x.permute(1, 2, 0).numpy() * 255 + 0.5).astype(np.uint8)


def _save_png(path: Path, arr: np.ndarray) -> None:
    from PIL import Image

    with atomic_path(path) as tmp:
        Image.fromarray(arr).save(tmp, format="PNG")


def contact_sheet(item: dict, view_names: list[str]) -> np.ndarray:
    """(rows * (H + label), 6 * W, 3) uint8 grid of a frame's images with text labels."""
    from PIL import Image, ImageDraw

    v, _, h, w = item["template_pos"].shape
    pad, label = 4, 14
    sheet = Image.new("RGB", (len(SHEET_COLUMNS) * (w + pad) + pad, v * (h + label + pad) + pad), (40, 40, 40))
    draw = ImageDraw.Draw(sheet)
    for s in range(v):
        for c, key in enumerate(SHEET_COLUMNS):
            mask = item["mask"] if key.startswith(("template", "target")) else item["body_mask"]
            tile = Image.fromarray(to_uint8(item[key][s], mask[s]))
            x, y = pad + c * (w + pad), pad + s * (h + label + pad)
            draw.text((x, y), f"{view_names[s]} {key}", fill=(230, 230, 230))
            sheet.paste(tile, (x, y + label))
    return np.asarray(sheet)


def render_frame_images(
    dataset_dir: str | os.PathLike,
    clip: str,
    frame: int,
    out_dir: str | os.PathLike,
    image_size: int = IMAGE_SIZE,
) -> list[Path]:
    """Write the images of ``frame`` of ``clip`` to ``out_dir``, ``image_size`` pixels square.

    Files: ``<view>_<body|target>_<pos|nrm>.png`` for views front and back (8 files) and
    ``contact_sheet.png``. Builds (and caches under ``<dataset>/render_cache``) whatever rasters, encoding
    and clip attributes are missing.

    Returns:
        The paths written, contact sheet last.
    """
    cache = RenderCache(dataset_dir, image_size)
    if clip not in cache.dataset.planned_clips:
        known = ", ".join(sorted(cache.dataset.clip_ids())[:5]) or "none finished"
        raise SkinfreeError(f"dataset {cache.dataset.root} has no clip {clip!r} (e.g. {known})")
    item = cache.frame_images(clip, frame)
    views = cache.garment_raster(item["template"]).view_names
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SkinfreeError(f"{out} exists and is not a folder")
    paths = []
    for s, view in enumerate(views):
        for key in FRAME_IMAGES:
            mask = item["body_mask"] if key.startswith("body") else item["mask"]
            p = out / f"{view}_{key}.png"
            _save_png(p, to_uint8(item[key][s], mask[s]))
            paths.append(p)
    p = out / "contact_sheet.png"
    _save_png(p, contact_sheet(item, views))
    paths.append(p)
    return paths
