"""``skinfree evaluate``'s computation: every method on the held-out clips, every metric (means per garment).

The report that lays the results out like the paper is :mod:`skinfree.viz.report`; both together are
:func:`skinfree.pipeline.evaluate.evaluate_and_report`.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np

from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.eval.methods import (Method, MethodPredictors, base_only_method, cache_predictions,
                                   fusion_ablation_methods, merge_methods, prediction_path)
from skinfree.eval.metrics import hausdorff, normal_error, penetration, rmse, rmse_clip, sted, wrinkle_ratio
from skinfree.io import atomic_write_json, load_npz

METRICS = ("rmse_mm", "hausdorff_mm", "sted", "inside_pct", "normal_err_deg", "wrinkle_ratio")
METRIC_TITLES = {"rmse_mm": "RMSE ↓", "hausdorff_mm": "Hausdorff ↓", "sted": "STED ↓", "inside_pct": "Inside % ↓",
                 "normal_err_deg": "Normal error ° ↓", "wrinkle_ratio": "Wrinkle ratio →1"}
log = logging.getLogger("skinfree.eval")


def clip_metrics(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray, body_v: np.ndarray, body_f: np.ndarray) -> dict:
    """All metrics of one clip: means over frames (mm, degrees or unitless) plus per-frame RMSE.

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
        "normal_err_deg": float(np.nanmean(normal_error(pred, gt, faces))),
        "wrinkle_ratio": wrinkle_ratio(pred, gt, faces),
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
    base_only: bool = False,
    split: str = "test",
) -> tuple[dict, list[Method]]:
    """Evaluate ``methods`` on the ``split`` clips of ``data`` (``test``, or ``val`` while choosing settings)
    into ``out`` (``predictions/``, ``metrics.json``).

    Returns the results and the methods evaluated (joined by label, plus the fusion ablation's and our first
    run's bases alone, :func:`base_only_method`, if asked).

    ``templates`` restricts the evaluation to those garments (None: every garment all methods cover).

    Results: ``{"methods": [...], "clips": {clip: {"template", "garment_type", method label: metrics}}}``.
    """
    from tqdm import tqdm

    ds = GarmentDataset(data)
    out = Path(out)
    methods = merge_methods(list(methods))
    if not methods:
        raise SkinfreeError("give at least one method (--runs)")
    ours = [m for m in methods if m.kind == "ours" and not m.base_only][:1]
    if base_only:
        methods += [base_only_method(m) for m in ours]
    if fusion_ablation:
        for m in ours:
            methods += fusion_ablation_methods(m)
    if split not in ("test", "val"):
        raise SkinfreeError(f"evaluate on the test or the val split, not {split!r}")
    clips = [c for c in ds.clip_ids(split) if templates is None or ds.planned_clips[c]["template"] in templates]
    if not clips:
        raise SkinfreeError(f"dataset {ds.root} has no finished {split} clip to evaluate on")
    covered = [c for c in clips if all(m.covers(ds.planned_clips[c]["template"]) for m in methods)]
    skipped = sorted({ds.planned_clips[c]["template"] for c in clips} - {ds.planned_clips[c]["template"]
                                                                           for c in covered})
    if not covered:
        raise SkinfreeError(f"no garment of {ds.root} is covered by every method ("
                            + "; ".join(f"{m.label}: {', '.join(m.templates or ['all'])}" for m in methods) + ")")
    if skipped:
        log.warning("not every method covers %s: those test clips are left out", ", ".join(skipped))
    clips = covered
    body = ds.body()
    preds = MethodPredictors(Path(data))
    # the dataset is recorded so that `skinfree view REPORT` finds the ground truth and the body
    results: dict = {"methods": [m.to_json() for m in methods], "clips": {}, "dataset": str(Path(ds.root).resolve()),
                     "split": split}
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
                if k in row[m.label]:  # evaluations made before a metric existed lack it
                    out.setdefault(g, {}).setdefault(m.label, {}).setdefault(k, []).append(row[m.label][k])
    return {g: {m: {k: float(np.mean(v)) for k, v in d.items()} for m, d in ms.items()} for g, ms in out.items()}


