"""``skinfree evaluate``'s computation: every method on the held-out clips, every metric (means per garment).

The report that lays the results out like the paper is :mod:`skinfree.viz.report`; both together are
:func:`skinfree.pipeline.evaluate.evaluate_and_report`.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from skinfree.body import get_body
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.eval.methods import (Method, MethodPredictors, cache_predictions, fusion_ablation_methods, merge_methods,
                                   prediction_path)
from skinfree.eval.metrics import hausdorff, penetration, rmse, rmse_clip, sted
from skinfree.io import atomic_write_json, load_npz

METRICS = ("rmse_mm", "hausdorff_mm", "sted", "inside_pct")
METRIC_TITLES = {"rmse_mm": "RMSE ↓", "hausdorff_mm": "Hausdorff ↓", "sted": "STED ↓", "inside_pct": "Inside % ↓"}
log = logging.getLogger("skinfree.eval")


def clip_metrics(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray, body_v: np.ndarray, body_f: np.ndarray) -> dict:
    """All metrics of one clip: means over frames (mm / unitless) plus per-frame RMSE.

    Args:
        pred, gt: (T, N, 3) predicted and ground-truth garment vertices, metres; faces: (F, 3).
        body_v: (T, V, 3) posed body vertices, metres; body_f: (F_b, 3).
    """
    pen = penetration(pred, body_v, body_f)
    return {
        "rmse_mm": float(rmse_clip(pred, gt)),
        "hausdorff_mm": float(np.mean(hausdorff(pred, gt))),
        "sted": float(sted(pred, gt, faces=faces)),
        "inside_pct": 100.0 * float(np.mean(pen.fraction)),
        "max_depth_mm": float(np.max(pen.max_depth_mm)),
        "per_frame_rmse_mm": [float(x) for x in rmse(pred, gt)],
    }


def evaluate_methods(
    methods: list[Method],
    data: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fusion_ablation: bool = False,
    progress: bool = True,
    templates: list[str] | None = None,
) -> tuple[dict, list[Method]]:
    """Evaluate ``methods`` on the test split of ``data`` into ``out`` (``predictions/``, ``metrics.json``).

    Returns the results and the methods evaluated (joined by label, plus the fusion ablation's if asked).

    ``templates`` restricts the evaluation to those garments (None: every garment all methods cover).

    Results: ``{"methods": [...], "clips": {clip: {"template", "garment_type", method label: metrics}}}``.
    """
    from tqdm import tqdm

    ds = GarmentDataset(data)
    out = Path(out)
    methods = merge_methods(list(methods))
    if not methods:
        raise SkinfreeError("give at least one method (--runs)")
    if fusion_ablation:
        for m in [m for m in methods if m.kind == "ours"][:1]:
            methods += fusion_ablation_methods(m)
    clips = [c for c in ds.clip_ids("test") if templates is None or ds.planned_clips[c]["template"] in templates]
    if not clips:
        raise SkinfreeError(f"dataset {ds.root} has no finished test clip to evaluate on")
    covered = [c for c in clips if all(m.covers(ds.planned_clips[c]["template"]) for m in methods)]
    skipped = sorted({ds.planned_clips[c]["template"] for c in clips} - {ds.planned_clips[c]["template"]
                                                                           for c in covered})
    if not covered:
        raise SkinfreeError(f"no garment of {ds.root} is covered by every method ("
                            + "; ".join(f"{m.label}: {', '.join(m.templates or ['all'])}" for m in methods) + ")")
    if skipped:
        log.warning("not every method covers %s: those test clips are left out", ", ".join(skipped))
    clips = covered
    body = get_body(ds.manifest.get("body", "anny"))
    preds = MethodPredictors(Path(data))
    # the dataset is recorded so that `skinfree view REPORT` finds the ground truth and the body
    results: dict = {"methods": [m.to_json() for m in methods], "clips": {}, "dataset": str(Path(ds.root).resolve())}
    bar = tqdm(total=len(clips) * len(methods), desc="evaluating", unit="clip", disable=not progress,
               dynamic_ncols=True)
    for cid in clips:
        clip = ds.load_clip(cid)
        tpl = ds.template(clip.template)
        bv = ds.body_vertices(clip).numpy()
        row = {"template": clip.template, "garment_type": tpl.garment_type, "frames": clip.num_frames}
        for m in methods:
            bar.set_postfix_str(f"{m.label} {cid}")
            cache_predictions(m, data, out, [cid], preds)
            v = load_npz(prediction_path(out, m.label, cid))["vertices"]
            row[m.label] = clip_metrics(v, clip.garment_vertices, tpl.faces, bv, body.faces.numpy())
            bar.update(1)
        results["clips"][cid] = row
    bar.close()
    atomic_write_json(out / "metrics.json", results)
    return results, methods


def clip_source(info: dict) -> str:
    """``"mocap"`` for a clip driven by recorded motion capture, else ``"procedural"``."""
    return "mocap" if info.get("kind") in ("mocap", "file") else "procedural"


def summarize(results: dict, methods: list[Method], clips: set[str] | None = None) -> dict[str, dict[str, dict[str, float]]]:
    """garment type -> method label -> metric -> mean over that garment's test clips (only ``clips`` if given)."""
    out: dict = {}
    for cid, row in results["clips"].items():
        if clips is not None and cid not in clips:
            continue
        g = row["garment_type"]
        for m in methods:
            for k in METRICS:
                out.setdefault(g, {}).setdefault(m.label, {}).setdefault(k, []).append(row[m.label][k])
    return {g: {m: {k: float(np.mean(v)) for k, v in d.items()} for m, d in ms.items()} for g, ms in out.items()}


