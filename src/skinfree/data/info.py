"""Summaries of a dataset (its preview pictures: :mod:`skinfree.viz.preview`)."""

from __future__ import annotations

import os

import numpy as np

from skinfree.data.dataset import GarmentDataset
from skinfree.data.realism import stale_templates, update_realism


def summarize(root: str | os.PathLike) -> dict:
    """Counts, frames, quality figures (max over frames) and sim cost per template and split, plus the
    per-garment realism figures of manifest.json (computed and stored there first where missing or stale)."""
    ds = GarmentDataset(root)
    rows = []
    for cid, info in sorted(ds.planned_clips.items()):
        row = {"clip": cid, "template": info["template"], "split": info["split"], "status": "pending"}
        if ds.clip_path(cid).exists():
            c = ds.load_clip(cid)
            row.update(
                status="done",
                frames=c.num_frames,
                inside_pct=100 * float(c.quality["inside_fraction"].max()),
                max_depth_mm=1000 * float(c.quality["max_depth_m"].max()),
                max_stretch=float(c.quality["max_stretch"].max()),
                motion_mm=1000 * float(np.linalg.norm(c.garment_vertices - c.garment_vertices[:1], axis=-1).max()),
            )
        elif ds.failed_path(cid).exists():
            row["status"] = "failed"
        rows.append(row)
    return {"root": str(ds.root), "preset": ds.manifest["preset"]["name"], "templates": ds.manifest["templates"],
            "body_shapes": ds.manifest["body_shapes"], "sim_templates": ds.manifest.get("sim_templates", {}),
            "clips": rows, "realism": _realism(ds)}


def _realism(ds: GarmentDataset) -> dict:
    """Stored realism figures, computed (and stored) first for garments whose figures are missing or stale."""
    if not stale_templates(ds):
        return ds.manifest.get("realism", {})
    # a read-only dataset (someone else's) still gets its figures printed, just not stored
    writable = os.access(ds.root, os.W_OK) and os.access(ds.root / "manifest.json", os.W_OK)
    return update_realism(ds.root, stale_only=True, write=writable)


def format_realism(realism: dict) -> list[str]:
    """Lines of a per-garment realism table (see :mod:`skinfree.data.realism` for the figures)."""
    if not realism:
        return []
    head = ("garment", "verts", "ease mm med/p90", "skin res mm mean/p95", "wrinkle deg", "inside% mean/max",
            "sim s/frame", "clips")

    def f(x, digits: int) -> str:
        return "-" if x is None else f"{x:.{digits}f}"  # None: the clips did not record it

    rows = [head]
    for name, r in sorted(realism.items()):
        rows.append((
            name, str(r["vertices"]), f"{f(r['ease_median_mm'], 1)}/{f(r['ease_p90_mm'], 1)}",
            f"{f(r['skinning_residual_mean_mm'], 1)}/{f(r['skinning_residual_p95_mm'], 1)}",
            f(r["wrinkle_angle_deg"], 2), f"{f(r['inside_pct'], 2)}/{f(r['inside_max_pct'], 2)}",
            f(r["sim_seconds_per_frame"], 3), str(r["clips"]),
        ))
    widths = [max(len(row[k]) for row in rows) for k in range(len(head))]
    lines = ["  realism (per garment):"]
    for i, row in enumerate(rows):
        cells = [row[0].ljust(widths[0])] + [c.rjust(w) for c, w in zip(row[1:], widths[1:])]
        lines.append("    " + "  ".join(cells))
        if i:
            reg = realism[row[0]]["ease_by_region"]
            lines.append("    " + " " * widths[0] + "  ease by region mm med/p90: "
                         + ", ".join(f"{k} {v['median_mm']:.1f}/{v['p90_mm']:.1f}" for k, v in reg.items()))
    return lines


def format_dataset_summary(s: dict) -> str:
    lines = [f"dataset {s['root']} (preset {s['preset']})"]
    for name, t in s["templates"].items():
        lines.append(f"  template {name}: {t['garment_type']}, {t['num_vertices']} vertices, {t['num_pins']} pins"
                     f"{', loose' if t['loose'] else ''}"
                     + "".join(f", {k}={v}" for k, v in s.get("sim_templates", {}).get(name, {}).items()))
    lines.append(f"  body shapes: {', '.join(s['body_shapes'])}")
    done = [r for r in s["clips"] if r["status"] == "done"]
    counts = {st: sum(r["status"] == st for r in s["clips"]) for st in ("done", "failed", "pending")}
    lines.append(f"  clips: {counts['done']} done, {counts['failed']} failed, {counts['pending']} pending "
                 f"({sum(r.get('frames', 0) for r in done)} frames)")
    if done:
        lines.append(f"  {'clip':<34} {'split':<5} {'frames':>6} {'inside%':>8} {'depth mm':>9} {'stretch':>8}"
                     f" {'moved mm':>9}")
        for r in s["clips"]:
            if r["status"] != "done":
                lines.append(f"  {r['clip']:<34} {r['split']:<5} {r['status']}")
                continue
            lines.append(f"  {r['clip']:<34} {r['split']:<5} {r['frames']:>6} {r['inside_pct']:>8.2f} "
                         f"{r['max_depth_mm']:>9.1f} {r['max_stretch']:>8.2f} {r['motion_mm']:>9.0f}")
    lines += format_realism(s.get("realism", {}))
    return "\n".join(lines)
