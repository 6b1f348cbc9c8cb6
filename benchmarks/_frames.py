"""One garment's frames of one split as stacked position images: shared by ``bench_learnability.py`` and the
closed-form probes of ``experiments/`` (which put this folder on ``sys.path``)."""

from __future__ import annotations

import numpy as np
import torch


def stack_frames(data: str, split: str, garment: str, image_size: int, every: int = 1,
                 history: tuple[int, ...] = (), encoding=None) -> dict:
    """Every ``every``-th frame of ``split`` of ``garment``: ``template_pos``, ``body_pos``, ``target_pos``
    (F, V, 3, H, W) float64 encoded images, ``clip`` (F,) clip ids, ``frame`` (F,) frame numbers, ``mocap``
    (F,) bool (``@`` in the clip id), ``mask`` (V, 1, H, W) the garment's silhouette, ``body_weight`` (V, 1, H, W)
    the share of each body pixel's skinning on the garment's bones (``model.base_garment_bones``; on the body of
    the garment's first clip of the split, as training takes it), ``loose`` whether the garment hangs free of the
    body (the anchor gain's switch) and ``mm`` the millimetres per image unit; with ``history`` (lags in frames)
    also ``body_pos_history`` (F, L, V, 3, H, W), the body images those frames before (as ``model.base_history``
    takes them). ``encoding``: another dataset's position encoding (default: this one's), returned as ``encoding``.

    Raises:
        SkinfreeError: the split holds no frame of the garment.
    """
    from skinfree.errors import SkinfreeError
    from skinfree.render.image_dataset import FrameImageDataset

    ds = FrameImageDataset(data, split, image_size, templates=[garment], history=history, encoding=encoding)
    if len(ds) == 0:
        raise SkinfreeError(f"{data} has no {split} frames of garment {garment!r}")
    items = [ds[i] for i in range(0, len(ds), max(1, every))]
    keys = ("template_pos", "body_pos", "target_pos") + (("body_pos_history",) if history else ())
    out = {k: torch.stack([it[k] for it in items]).double() for k in keys}
    out["clip"] = np.array([it["clip_id"] for it in items])
    out["frame"] = np.array([int(it["frame"]) for it in items])
    out["mocap"] = torch.tensor(["@" in c for c in out["clip"]])
    out["mask"] = items[0]["mask"]
    out["body_weight"] = ds.garment_bone_weight(garment).float()
    out["loose"] = bool(ds.cache.dataset.template(garment).loose)
    out["mm"] = float(np.asarray(ds.cache.encoding().scale).reshape(-1)[0]) * 1000
    out["encoding"] = ds.cache.encoding()
    return out
