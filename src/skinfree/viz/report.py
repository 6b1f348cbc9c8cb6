"""The evaluation report laid out like the paper: tables (Markdown and HTML), error plots, side-by-side images.

The numbers come from :mod:`skinfree.eval.evaluate`; this module only lays them out and draws.
"""

from __future__ import annotations

import html
import shlex
from pathlib import Path

import matplotlib
import numpy as np
from PIL import Image

from skinfree.eval.evaluate import METRIC_TITLES, METRICS, clip_source, summarize
from skinfree.eval.methods import Method, prediction_path
from skinfree.io import atomic_path, atomic_write_text, load_npz
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.video import render_comparison_frames
from skinfree.viz.viewer import DEFAULT_HOST, DEFAULT_PORT

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402


def _fmt(k: str, v: float | None) -> str:
    if v is None:
        return "—"
    return f"{v:.4f}" if k == "sted" else f"{v:.2f}"


def _badness(k: str, v: float) -> float:
    return abs(v - 1.0) if k == "wrinkle_ratio" else v  # as wrinkled as the truth is best


def _table(summary: dict, labels: list[str], metrics=("rmse_mm", "hausdorff_mm", "sted")) -> list[list[str]]:
    garments = sorted(summary)
    head = ["Method"] + [f"{g} {METRIC_TITLES[k]}" for g in garments for k in metrics]
    rows = [head]
    best = {(g, k): min((_badness(k, summary[g][lab][k]) for lab in labels if k in summary[g][lab]), default=None)
            for g in garments for k in metrics}
    for lab in labels:
        r = [lab]
        for g in garments:
            for k in metrics:
                v = summary[g][lab].get(k)
                s = _fmt(k, v)
                r.append(f"**{s}**" if len(labels) > 1 and v is not None and _badness(k, v) == best[(g, k)] else s)
        rows.append(r)
    return rows


def _md_table(rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(rows[0]) + " |", "|" + "---|" * len(rows[0])]
    lines += ["| " + " | ".join(r) + " |" for r in rows[1:]]
    return "\n".join(lines)


def _html_table(rows: list[list[str]]) -> str:
    def cell(tag, s):
        s = html.escape(s)
        if s.startswith("**") and s.endswith("**"):
            s = f"<b>{s[2:-2]}</b>"
        return f"<{tag}>{s}</{tag}>"

    body = "".join("<tr>" + "".join(cell("td", c) for c in r) + "</tr>" for r in rows[1:])
    return f"<table><tr>{''.join(cell('th', c) for c in rows[0])}</tr>{body}</table>"


def paper_tables(summary: dict, methods: list[Method]) -> list[tuple[str, list[str]]]:
    """(title, method labels) of each paper-style table that the evaluated methods can fill."""
    ours = [m.label for m in methods if m.role == "ours"]
    main = ours[:1]
    by_role = {m.role: m.label for m in methods}
    tables = [("All methods", [m.label for m in methods])]
    skin = [by_role[r] for r in ("lbs",) if r in by_role]
    if skin and main:
        tables.append(("Table 1/2 — skinning-based vs skinning-free", skin + main))
    v3 = [by_role[r] for r in ("it_lbs", "lbs_it") if r in by_role]
    if v3 and main:
        tables.append(("Table 3 — mixing LBS with image transfer", v3 + main))
    v4 = [by_role[r] for r in ("mlp3d", "gcn3d", "auto_uv") if r in by_role] + ours[1:]
    if v4 and main:
        tables.append(("Table 4 (left) — variants of image transfer", v4 + main))
    fus = [m.label for m in methods if m.role.startswith("fusion:")]
    if fus and main:
        tables.append(("Table 4 (right) — fusion losses", fus + main))
    return tables


def write_report(results: dict, ds, out: Path, methods: list[Method], images: bool = True) -> Path:
    """Write ``out/report.md`` and ``report.html`` (tables, per-clip breakdown, error-over-time plots,
    side-by-side images) of ``results`` from :func:`~skinfree.eval.evaluate.evaluate_methods`; returns report.md."""
    summary = summarize(results, methods)
    split = results.get("split", "test")
    md = ["# skinfree evaluation", "",
          f"Dataset `{ds.root}`, {split} split ({len(results['clips'])} clips). Distances in mm (RMSE over all "
          "vertices and frames of a clip; Hausdorff per frame, averaged), STED unitless, Inside % = garment "
          "vertices inside the body (winding number), averaged over frames; normal error = mean angle between "
          "predicted and true vertex normals; wrinkle ratio = the prediction's wrinkle angle over the truth's (1: as "
          f"wrinkled, below 1: smoother). Means over a garment's {split} clips.",
          ""]
    htm = [f"<h1>skinfree evaluation</h1><p>{html.escape(md[2])}</p>"]
    for title, labels in paper_tables(summary, methods):
        metrics = ("rmse_mm", "hausdorff_mm", "sted") if title != "All methods" else METRICS
        rows = _table(summary, labels, metrics)
        md += [f"## {title}", "", _md_table(rows), ""]
        htm += [f"<h2>{html.escape(title)}</h2>", _html_table(rows)]
    # procedural vs motion-capture test clips
    groups: dict[str, set[str]] = {}
    for cid in results["clips"]:
        groups.setdefault(clip_source(ds.planned_clips.get(cid, {})), set()).add(cid)
    if len(groups) > 1:
        for g in ("procedural", "mocap"):
            title = (f"All methods — {'motion-capture' if g == 'mocap' else 'procedural'} {split} clips "
                     f"({len(groups[g])})")
            rows = _table(summarize(results, methods, groups[g]), [m.label for m in methods], METRICS)
            md += [f"## {title}", "", _md_table(rows), ""]
            htm += [f"<h2>{html.escape(title)}</h2>", _html_table(rows)]
    # per-clip breakdown
    rows = [["Clip", "Method", *[METRIC_TITLES[k] for k in METRICS]]]
    for cid, row in results["clips"].items():
        for m in methods:
            rows.append([cid, m.label, *[_fmt(k, row[m.label].get(k)) for k in METRICS]])
    md += ["## Per clip", "", _md_table(rows), ""]
    htm += ["<h2>Per clip</h2>", _html_table(rows)]
    md_v, htm_v = _viewer_section(out, list(results["clips"]))
    md += md_v
    htm += htm_v
    if images:
        pics = _pictures(results, ds, out, methods, summary)
        md += ["## Pictures", ""] + [f"![{p.stem}]({p.relative_to(out)})" for p in pics]
        htm += ["<h2>Pictures</h2>"] + [f'<p><img src="{p.relative_to(out)}" style="max-width:100%"></p>'
                                         for p in pics]
    atomic_write_text(out / "report.md", "\n".join(md) + "\n")
    style = "<style>body{font-family:sans-serif;max-width:1200px;margin:auto}table{border-collapse:collapse}" \
            "td,th{border:1px solid #ccc;padding:3px 8px;text-align:right}td:first-child{text-align:left}</style>"
    atomic_write_text(out / "report.html", f"<!doctype html><meta charset=utf-8><title>skinfree evaluation</title>"
                                          f"{style}{''.join(htm)}\n")
    return out / "report.md"


def _viewer_section(out: Path, clips: list[str]) -> tuple[list[str], list[str]]:
    """Markdown and HTML telling how to look at each clip in 3D with ``skinfree view`` (a local server streams
    the meshes, so the page cannot live inside this static report; the link works while it runs)."""
    cmds = [f"skinfree view {shlex.quote(str(out))} --clip {shlex.quote(c)}" for c in clips]
    url = f"http://{DEFAULT_HOST}:{DEFAULT_PORT}/"
    text = ("Turn the garments around and scrub through time: ground truth, ours and the clip's best other method "
            "side by side, coloured by per-vertex error (mm). Run one of these commands ({install}; add {compare} "
            "for other methods), then open {url} (Ctrl-C stops it).")
    md = ["## Interactive 3D viewer", "",
          text.format(install="needs `pip install 'skinfree[viewer]'`", compare="`--compare LABEL`", url=url), "",
          "```bash", *cmds, "```", ""]
    htm = ["<h2>Interactive 3D viewer</h2>",
           "<p>" + html.escape(text).format(install="needs <code>pip install 'skinfree[viewer]'</code>",
                                            compare="<code>--compare LABEL</code>",
                                            url=f'<a href="{url}">{url}</a>') + "</p>",
           "<pre>" + "\n".join(html.escape(c) for c in cmds) + "</pre>"]
    return md, htm


def _pictures(results: dict, ds, out: Path, methods: list[Method], summary: dict) -> list[Path]:
    pics = []
    for cid, row in results["clips"].items():
        fig, ax = plt.subplots(figsize=(7, 3.2))
        for m in methods:
            ax.plot(row[m.label]["per_frame_rmse_mm"], label=m.label, lw=1.5 if m.role == "ours" else 1.0)
        ax.set_xlabel("frame")
        ax.set_ylabel("RMSE (mm)")
        ax.set_title(cid, fontsize=9)
        ax.legend(fontsize=7)
        fig.tight_layout()
        p = out / "plots" / f"{cid}_rmse.png"
        with atomic_path(p) as tmp:
            fig.savefig(tmp, dpi=100, format="png")
        plt.close(fig)
        pics.append(p)
    pics += _side_by_side(results, ds, out, methods)
    return pics


def _side_by_side(results: dict, ds, out: Path, methods: list[Method]) -> list[Path]:
    """GT | ours | best baseline with error colour maps, at the middle frame of each test clip."""
    ours = next((m for m in methods if m.role == "ours"), None)
    others = [m for m in methods if m.kind == "baseline"]
    body = ds.body()
    pics = []
    for cid, row in results["clips"].items():
        shown = [m for m in [ours] if m is not None]
        if others:
            shown.append(min(others, key=lambda m: row[m.label]["rmse_mm"]))
        clip = ds.load_clip(cid)
        t = clip.num_frames // 2
        tpl = ds.template(clip.template)
        bv = ds.body_vertices(clip).numpy()[t : t + 1]
        vmax = max(1.0, max(float(np.max(np.linalg.norm(
            load_npz(prediction_path(out, m.label, cid))["vertices"][t] - clip.garment_vertices[t],
            axis=-1))) * 1000 for m in shown))
        panels = []
        for m in shown:
            v = load_npz(prediction_path(out, m.label, cid))["vertices"][t : t + 1]
            seq = GarmentSequence(v, tpl.faces, clip.motion.fps, clip.garment_vertices[t : t + 1], bv,
                                  body.faces.numpy(), name=f"{m.label}")
            panels.append(next(render_comparison_frames(seq, views=("front",), size=(240, 360), vmax_mm=vmax,
                                                        frame_offset=t, clip_frames=clip.num_frames)))
        if not panels:
            continue
        w = max(p.shape[1] for p in panels)
        img = np.concatenate([np.pad(p, ((0, 0), (0, w - p.shape[1]), (0, 0)), constant_values=255) for p in panels])
        p = out / "images" / f"{cid}_frame{t:03d}.png"
        with atomic_path(p) as tmp:
            Image.fromarray(img).save(tmp, format="PNG")
        pics.append(p)
    return pics
