"""Preview pictures of a dataset's clips: body and garment from the front and the side."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.viz.meshplot import save_preview


def preview_dataset(
    root: str | os.PathLike,
    out: str | os.PathLike,
    clips: list[str] | None = None,
    frames: list[int] | None = None,
    num_frames: int = 5,
) -> list[Path]:
    """Write one PNG per clip (front and side rows, body + garment) of chosen or evenly spaced frames.

    Args:
        root: the dataset folder.
        out: folder for ``CLIP.png``.
        clips: clip ids (None: every finished clip).
        frames: frame indices (None: ``num_frames`` evenly spaced ones).

    Returns:
        The PNG paths written.
    """
    ds = GarmentDataset(root)
    clips = clips or ds.clip_ids()
    if not clips:
        raise SkinfreeError(f"dataset {root} has no finished clip to preview")
    body = ds.body()
    out = Path(out)
    written = []
    for cid in clips:
        c = ds.load_clip(cid)
        tpl = ds.template(c.template)
        bv = ds.body_vertices(c).numpy()
        idx = frames if frames else sorted(set(np.linspace(0, c.num_frames - 1, num_frames).astype(int).tolist()))
        bad = [i for i in idx if not 0 <= i < c.num_frames]
        if bad:
            raise SkinfreeError(f"clip {cid} has {c.num_frames} frames; frame {bad[0]} does not exist")
        panels = [(f"{cid}\nframe {i}", bv[i], body.faces.numpy(), c.garment_vertices[i], tpl.faces) for i in idx]
        path = out / f"{cid}.png"
        save_preview(path, panels)
        written.append(path)
    return written
