"""``skinfree demo``: the whole loop on the embedded default, in one command.

Stages (each reused when its output is already complete, so a re-run continues where it stopped):
simulate the ``demo`` dataset -> train f_p and f_n (CPU config) -> fit the LBS baseline -> predict the
held-out clips -> evaluate against ground truth and LBS -> export an animation and a GLB.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path

from skinfree.baselines.registry import fit_baseline
from skinfree.body import get_body
from skinfree.data.dataset import GarmentDataset
from skinfree.data.generate import generate
from skinfree.errors import SkinfreeError
from skinfree.eval.evaluate import summarize
from skinfree.eval.methods import Method, prediction_path
from skinfree.io import atomic_write_json, load_npz
from skinfree.pipeline.evaluate import evaluate_and_report
from skinfree.train.run import train_run
from skinfree.viz.export import export_glb
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.video import render_comparison_video

STAGES = ("simulate", "train f_p", "train f_n", "fit LBS", "evaluate", "export")
# rough seconds per stage on an idle 2-core machine, to weight the one progress bar
WEIGHTS = {"simulate": 240, "train f_p": 240, "train f_n": 240, "fit LBS": 60, "evaluate": 150, "export": 40}


def run_demo(
    out: str | os.PathLike = "runs/demo",
    *,
    preset: str = "demo",
    train_minutes: float = 3.5,
    iterations: int = 1200,
    jobs: int = 2,
    progress: bool = True,
) -> dict:
    """Run (or finish) the demo into ``out``; returns {name: path} of the files it produced."""
    from tqdm import tqdm

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data, run, lbs, report = out / "data", out / "run", out / "baselines" / "lbs", out / "report"
    logging.getLogger("skinfree").setLevel(logging.WARNING)
    bar = tqdm(total=sum(WEIGHTS.values()), desc="demo", unit="", bar_format="{l_bar}{bar}| {elapsed} {postfix}",
               disable=not progress, dynamic_ncols=True)
    t_start = time.perf_counter()
    timings: dict[str, float] = {}

    def stage(name: str):
        bar.set_postfix_str(name)
        timings[name] = time.perf_counter()

    def done(name: str):
        timings[name] = time.perf_counter() - timings[name]
        bar.update(WEIGHTS[name])

    # 1. ground truth
    stage("simulate")
    s = generate(preset, data, jobs=jobs, progress=False)
    if s["failed"]:
        raise SkinfreeError(f"simulation failed for {', '.join(s['failed'])}: see {data}/clips/*.failed.json")
    done("simulate")

    # 2. networks
    over = [f"iterations={iterations}", f"max_minutes={train_minutes}"]
    for mod, name in (("pos", "train f_p"), ("nrm", "train f_n")):
        stage(name)
        resume = (run / "config.json").exists()
        train_run(run, data, None if resume else "cpu", [] if resume else over, resume=resume, modality=mod,
                  quiet=True)
        done(name)

    # 3. baseline
    stage("fit LBS")
    template = _only_template(data)
    fit_baseline("lbs", data, template, lbs, progress=False)
    done("fit LBS")

    # 4. evaluation (predicts every held-out clip, cached)
    stage("evaluate")
    methods = [Method("skinfree (ours)", "ours", run, "ours"), Method("LBS + displacement", "baseline", lbs, "lbs")]
    res, _ = evaluate_and_report(methods, data, report, progress=False)
    done("evaluate")

    # 5. exports of the first held-out clip
    stage("export")
    ds = GarmentDataset(data)
    cid = ds.clip_ids("test")[0]
    clip = ds.load_clip(cid)

    pred = load_npz(prediction_path(report, methods[0].label, cid))["vertices"]
    body = get_body()
    seq = GarmentSequence(pred, ds.template(clip.template).faces, clip.motion.fps, clip.garment_vertices,
                          ds.body_vertices(clip).numpy(), body.faces.numpy(), name=cid)
    seq_path = seq.save(out / "prediction" / f"{cid}.npz")
    video = out / "prediction" / f"{cid}.mp4"
    if not video.exists():
        try:
            render_comparison_video(seq, video, views=("front", "side"))
        except SkinfreeError:  # no ffmpeg: fall back to a GIF
            video = render_comparison_video(seq, video.with_suffix(".gif"), views=("front", "side"))
    glb = out / "prediction" / f"{cid}.glb"
    if not glb.exists():
        export_glb(seq, glb, with_body=True)
    done("export")
    bar.close()

    summary = summarize(res, methods)
    files = {
        "report": str(report / "report.md"),
        "report_html": str(report / "report.html"),
        "animation": str(video),
        "glb": str(glb),
        "sequence": str(seq_path),
        "images": str(report / "images"),
        "dataset": str(data),
        "run": str(run),
    }
    atomic_write_json(out / "summary.json", {"files": files, "metrics": summary, "seconds": {
        **{k: round(v, 1) for k, v in timings.items()}, "total": round(time.perf_counter() - t_start, 1)}})
    return {"files": files, "metrics": summary, "seconds": time.perf_counter() - t_start}


def _only_template(data: Path) -> str:
    names = GarmentDataset(data).template_names
    if len(names) != 1:
        raise SkinfreeError(f"the demo expects one garment, {data} has {names}")
    return names[0]


def format_demo_summary(r: dict) -> str:
    """The demo's result as printed lines: minutes, mean figures per method, the files written."""
    lines = [f"demo finished in {r['seconds'] / 60:.1f} min"]
    for g, ms in r["metrics"].items():
        for lab, d in ms.items():
            lines.append(f"  {g} {lab:<22} RMSE {d['rmse_mm']:6.2f} mm  Hausdorff {d['hausdorff_mm']:6.2f} mm  "
                         f"STED {d['sted']:.4f}")
    lines.append("files:")
    lines += [f"  {k:<12} {v}" for k, v in r["files"].items()]
    return "\n".join(lines)
