"""``skinfree evaluate``: every method on the held-out clips, every metric, a report laid out like the paper.

Methods are folders: an image-transfer run (``skinfree train``; has ``dataset.json``) or a trained baseline
(has ``baseline.json``). One label given for several folders that cover different garments (the paper trains
one model per garment) makes one method: ``--runs lbs=B/tshirt lbs=B/dress``. Predictions are cached per method and clip under ``REPORT/predictions`` (atomic), so
an interrupted evaluation resumes where it stopped.
"""

from __future__ import annotations

import argparse
import html
import json
import logging
import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path, atomic_save_npz, atomic_write_json, atomic_write_text, load_npz

METRICS = ("rmse_mm", "hausdorff_mm", "sted", "inside_pct")
METRIC_TITLES = {"rmse_mm": "RMSE ↓", "hausdorff_mm": "Hausdorff ↓", "sted": "STED ↓", "inside_pct": "Inside % ↓"}
FUSION_ABLATION = ("init", "init+Le", "init+Le+Lr", "full")
log = logging.getLogger("skinfree.eval")


@dataclass
class Method:
    """A method to evaluate: ``label`` (report name), ``kind`` (ours | baseline), its folder and, for our
    runs, the fusion preset; ``role`` is the baseline's registry name or ``ours``.

    ``templates`` are the garments it covers (None: every garment of the dataset); ``parts`` maps each
    garment to its own folder when the method is one model per garment (then ``path`` is the first).
    """

    label: str
    kind: str
    path: Path
    role: str
    fusion: str = "full"
    templates: list[str] | None = None
    parts: dict[str, Path] = field(default_factory=dict)

    def covers(self, template: str) -> bool:
        return self.templates is None or template in self.templates

    def folder(self, template: str) -> Path:
        """The folder whose model predicts garment ``template``."""
        if not self.covers(template):
            raise SkinfreeError(f"method {self.label!r} has no model for garment {template!r}")
        return self.parts.get(template, self.path)

    @classmethod
    def from_json(cls, d: dict) -> "Method":
        return cls(**{**d, "path": Path(d["path"]), "parts": {t: Path(p) for t, p in d["parts"].items()}})

    def to_json(self) -> dict:
        return {"label": self.label, "kind": self.kind, "path": str(self.path), "role": self.role,
                "fusion": self.fusion, "templates": self.templates,
                "parts": {t: str(p) for t, p in self.parts.items()}}


def fusion_ablation_methods(m: Method) -> list[Method]:
    """``m`` with each reduced fusion preset (Table 4, right) and the fast linear fusion, labelled
    ``LABEL [preset]``."""
    return [replace(m, label=f"{m.label} [{f}]", role="fusion:" + f, fusion=f)
            for f in (*FUSION_ABLATION[:-1], "fast")]


def parse_method(spec: str) -> Method:
    """``LABEL=PATH`` or ``PATH`` (label = folder name)."""
    label, _, path = spec.rpartition("=") if "=" in spec else ("", "", spec)
    p = Path(path)
    if (p / "baseline.json").exists():
        info = json.loads((p / "baseline.json").read_text())
        tpl = (info.get("meta") or {}).get("template")
        return Method(label or p.name, "baseline", p, info.get("name", "baseline"), templates=[tpl] if tpl else None)
    if (p / "dataset.json").exists() and (p / "config.json").exists():
        from skinfree.fusion.predict import run_templates

        return Method(label or p.name, "ours", p, "ours", templates=run_templates(p))
    raise SkinfreeError(f"{p} is neither a training run (skinfree train) nor a trained baseline")


def merge_methods(methods: list[Method]) -> list[Method]:
    """Join methods that share a label into one method with a folder per garment (order kept)."""
    groups: dict[str, list[Method]] = {}
    for m in methods:
        groups.setdefault(m.label, []).append(m)
    out = []
    for label, ms in groups.items():
        if len(ms) == 1:
            out.append(ms[0])
            continue
        if len({(m.kind, m.role, m.fusion) for m in ms}) != 1:
            raise SkinfreeError(f"the folders labelled {label!r} hold different kinds of method")
        parts: dict[str, Path] = {}
        for m in ms:
            if m.templates is None:
                raise SkinfreeError(f"{m.path} covers every garment, so it cannot share the label {label!r} "
                                    "with other folders")
            for t in m.templates:
                if t in parts:
                    raise SkinfreeError(f"two folders labelled {label!r} both cover garment {t!r}: "
                                        f"{parts[t]} and {m.path}")
                parts[t] = m.path
        out.append(replace(ms[0], templates=sorted(parts), parts=parts))
    return out


class _Predictors:
    def __init__(self, data: Path) -> None:
        self.data = data
        self._ours: dict = {}

    def predict(self, m: Method, clip) -> np.ndarray:
        if m.kind == "baseline":
            from skinfree.baselines.base import predict_baseline

            return predict_baseline(m.folder(clip.template), clip.motion.poses, clip.motion.root_translation, clip.body_shape)
        from skinfree.fusion.fuse import FusionConfig
        from skinfree.fusion.predict import GarmentPredictor

        path = m.folder(clip.template)
        key = (str(path), m.fusion)
        if key not in self._ours:
            self._ours[key] = GarmentPredictor(path, self.data, FusionConfig.preset(m.fusion))
        gp = self._ours[key]
        return gp.predict(clip.template, clip.motion.poses, clip.motion.root_translation, clip.body_shape).vertices


def prediction_path(report: str | os.PathLike, label: str, clip_id: str) -> Path:
    """Where ``evaluate`` caches method ``label``'s prediction of a clip."""
    return Path(report) / "predictions" / _safe(label) / f"{clip_id}.npz"


def cache_predictions(m: Method, data: str | os.PathLike, report: str | os.PathLike, clip_ids: list[str],
                      predictors: "_Predictors | None" = None) -> None:
    """Predict the clips ``clip_ids`` of dataset ``data`` with ``m`` unless cached (atomic, resumable)."""
    from skinfree.data.dataset import GarmentDataset

    ds = GarmentDataset(data)
    preds = predictors or _Predictors(Path(data))
    for cid in clip_ids:
        cache = prediction_path(report, m.label, cid)
        if cache.exists():
            continue
        clip = ds.load_clip(cid)
        v = np.asarray(preds.predict(m, clip), np.float32)
        if v.shape != clip.garment_vertices.shape:
            raise SkinfreeError(f"{m.label} predicted {v.shape} for clip {cid}, expected "
                                f"{clip.garment_vertices.shape}")
        atomic_save_npz(cache, vertices=v)


def clip_metrics(pred: np.ndarray, gt: np.ndarray, faces: np.ndarray, body_v: np.ndarray, body_f: np.ndarray) -> dict:
    """All metrics of one clip: means over frames (mm / unitless) plus per-frame RMSE."""
    from skinfree.eval.metrics import hausdorff, penetration, rmse, rmse_clip, sted

    pen = penetration(pred, body_v, body_f)
    return {
        "rmse_mm": float(rmse_clip(pred, gt)),
        "hausdorff_mm": float(np.mean(hausdorff(pred, gt))),
        "sted": float(sted(pred, gt, faces=faces)),
        "inside_pct": 100.0 * float(np.mean(pen.fraction)),
        "max_depth_mm": float(np.max(pen.max_depth_mm)),
        "per_frame_rmse_mm": [float(x) for x in rmse(pred, gt)],
    }


def evaluate(
    methods: list[Method],
    data: str | os.PathLike,
    out: str | os.PathLike,
    *,
    fusion_ablation: bool = False,
    images: bool = True,
    progress: bool = True,
    templates: list[str] | None = None,
) -> dict:
    """Evaluate ``methods`` on the test split of ``data``; write the report to ``out``; return the results.

    ``templates`` restricts the evaluation to those garments (None: every garment all methods cover).

    Results: ``{"methods": [...], "clips": {clip: {"template", "garment_type", method label: metrics}}}``.
    """
    from tqdm import tqdm

    from skinfree.data.dataset import GarmentDataset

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
    from skinfree.body import get_body

    body = get_body(ds.manifest.get("body", "anny"))
    preds = _Predictors(Path(data))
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
    write_report(results, ds, out, methods, images=images)
    return results


def _safe(label: str) -> str:
    return "".join(ch if ch.isalnum() or ch in "-_." else "_" for ch in label)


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


def _fmt(k: str, v: float) -> str:
    return f"{v:.4f}" if k == "sted" else f"{v:.2f}"


def _table(summary: dict, labels: list[str], metrics=("rmse_mm", "hausdorff_mm", "sted")) -> list[list[str]]:
    garments = sorted(summary)
    head = ["Method"] + [f"{g} {METRIC_TITLES[k]}" for g in garments for k in metrics]
    rows = [head]
    best = {(g, k): min(summary[g][lab][k] for lab in labels) for g in garments for k in metrics}
    for lab in labels:
        r = [lab]
        for g in garments:
            for k in metrics:
                v = summary[g][lab][k]
                s = _fmt(k, v)
                r.append(f"**{s}**" if len(labels) > 1 and v == best[(g, k)] else s)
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
    """report.md and report.html (tables, per-clip breakdown, error-over-time plots, side-by-side images)."""
    summary = summarize(results, methods)
    md = ["# skinfree evaluation", "",
          f"Dataset `{ds.root}`, test split ({len(results['clips'])} clips). Distances in mm (RMSE over all "
          "vertices and frames of a clip; Hausdorff per frame, averaged), STED unitless, Inside % = garment "
          "vertices inside the body (winding number), averaged over frames. Means over a garment's test clips.",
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
            title = f"All methods — {'motion-capture' if g == 'mocap' else 'procedural'} test clips ({len(groups[g])})"
            rows = _table(summarize(results, methods, groups[g]), [m.label for m in methods], METRICS)
            md += [f"## {title}", "", _md_table(rows), ""]
            htm += [f"<h2>{html.escape(title)}</h2>", _html_table(rows)]
    # per-clip breakdown
    rows = [["Clip", "Method", *[METRIC_TITLES[k] for k in METRICS]]]
    for cid, row in results["clips"].items():
        for m in methods:
            rows.append([cid, m.label, *[_fmt(k, row[m.label][k]) for k in METRICS]])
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
    import shlex

    from skinfree.viz.viewer import DEFAULT_HOST, DEFAULT_PORT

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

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
    from PIL import Image

    from skinfree.body import get_body
    from skinfree.viz.sequence import GarmentSequence
    from skinfree.viz.video import render_comparison_frames

    ours = next((m for m in methods if m.role == "ours"), None)
    others = [m for m in methods if m.kind == "baseline"]
    body = get_body(ds.manifest.get("body", "anny"))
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


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from skinfree.threads import set_threads

    set_threads(a.threads)
    methods = merge_methods([parse_method(s) for s in a.runs])
    res = evaluate(methods, a.data, a.out, fusion_ablation=a.fusion_ablation, images=not a.no_images,
                   progress=not a.quiet)
    summary = summarize(res, methods)
    for g, ms in summary.items():
        for lab, d in ms.items():
            print(f"{g:<8} {lab:<24} RMSE {d['rmse_mm']:7.2f} mm  Hausdorff {d['hausdorff_mm']:7.2f} mm  "
                  f"STED {d['sted']:.4f}  inside {d['inside_pct']:.2f}%")
    print(f"report: {Path(a.out) / 'report.md'} and report.html")
    return 0


def register_cli(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("evaluate", help="evaluate runs and baselines on the test clips; write a report")
    e.add_argument("--runs", nargs="+", required=True, metavar="[LABEL=]PATH",
                   help="training runs (skinfree train) and trained baselines; repeat a label for one "
                        "folder per garment")
    e.add_argument("--data", type=Path, required=True, help="dataset folder (its test split is used)")
    e.add_argument("--out", type=Path, required=True, help="report folder (resumable)")
    e.add_argument("--fusion-ablation", action="store_true",
                   help="also evaluate the first run with fusion stages switched off (Table 4, right)")
    e.add_argument("--no-images", action="store_true", help="tables and plots only")
    from skinfree.threads import add_threads_argument

    add_threads_argument(e)
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=_cmd_evaluate)
