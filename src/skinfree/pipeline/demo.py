"""``skinfree demo``: the whole loop on the embedded default, in one command.

Stages (each reused when its output is already complete, so a re-run continues where it stopped):
simulate the ``demo`` dataset -> train f_p and f_n (CPU config) -> fit the LBS baseline -> predict the
held-out clips -> evaluate against ground truth and LBS -> export an animation and a GLB.
"""

from __future__ import annotations

import logging
import os
import time
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from skinfree.baselines.registry import BASELINES, fit_baseline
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
    iterations: int = 250,
    jobs: int = 2,
    progress: bool = True,
) -> dict:
    """Run (or finish) the demo into ``out``; returns {name: path} of the files it produced."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    data, run, lbs, report = out / "data", out / "run", out / "baselines" / "lbs", out / "report"
    logging.getLogger("skinfree").setLevel(logging.WARNING)
    stages = _Stages(progress)

    # 1. ground truth
    with stages("simulate"):
        s = generate(preset, data, jobs=jobs, progress=False)
        if s["failed"]:
            raise SkinfreeError(f"simulation failed for {', '.join(s['failed'])}: see {data}/clips/*.failed.json")

    # 2. networks
    over = [f"iterations={iterations}", f"max_minutes={train_minutes}"]
    for mod, name in (("pos", "train f_p"), ("nrm", "train f_n")):
        with stages(name):
            resume = (run / "config.json").exists()
            train_run(run, data, None if resume else "cpu", [] if resume else over, resume=resume, modality=mod,
                      quiet=True)

    # 3. baseline
    with stages("fit LBS"):
        fit_baseline("lbs", data, _only_template(data), lbs, progress=False)

    # 4. evaluation (predicts every held-out clip, cached)
    with stages("evaluate"):
        methods = [Method("skinfree (ours)", "ours", run, "ours"),
                   Method(BASELINES["lbs"].label, "baseline", lbs, "lbs")]
        res, _ = evaluate_and_report(methods, data, report, progress=False, base_only=True)

    # 5. exports of the first held-out clip
    with stages("export"):
        exported = _export_first_test_clip(data, report, methods[0].label, out / "prediction")
    stages.close()

    summary = summarize(res, methods)
    files = {"report": str(report / "report.md"), "report_html": str(report / "report.html"), **exported,
             "images": str(report / "images"), "dataset": str(data), "run": str(run)}
    atomic_write_json(out / "summary.json", {"files": files, "metrics": summary, "seconds": {
        **{k: round(v, 1) for k, v in stages.seconds.items()}, "total": round(stages.elapsed(), 1)}})
    return {"files": files, "metrics": summary, "seconds": stages.elapsed()}


class _Stages:
    """The demo's one progress bar, advanced by each stage's rough weight, and the seconds each stage took."""

    def __init__(self, progress: bool) -> None:
        from tqdm import tqdm

        self.bar = tqdm(total=sum(WEIGHTS.values()), desc="demo", unit="",
                        bar_format="{l_bar}{bar}| {elapsed} {postfix}", disable=not progress, dynamic_ncols=True)
        self.t_start = time.perf_counter()
        self.seconds: dict[str, float] = {}

    @contextmanager
    def __call__(self, name: str) -> Iterator[None]:
        """Time stage ``name`` (one of :data:`STAGES`); the bar moves on when it ends without an error."""
        self.bar.set_postfix_str(name)
        t0 = time.perf_counter()
        yield
        self.seconds[name] = time.perf_counter() - t0
        self.bar.update(WEIGHTS[name])

    def elapsed(self) -> float:
        """Seconds since the demo started."""
        return time.perf_counter() - self.t_start

    def close(self) -> None:
        self.bar.close()


def _export_first_test_clip(data: Path, report: Path, label: str, folder: Path) -> dict[str, str]:
    """Method ``label``'s cached prediction of the first held-out clip as a sequence file, a comparison video
    (a GIF where there is no ffmpeg) and a GLB under ``folder``; returns their paths by name."""
    ds = GarmentDataset(data)
    cid = ds.clip_ids("test")[0]
    clip = ds.load_clip(cid)
    pred = load_npz(prediction_path(report, label, cid))["vertices"]
    seq = GarmentSequence(pred, ds.template(clip.template).faces, clip.motion.fps, clip.garment_vertices,
                          ds.body_vertices(clip).numpy(), ds.body().faces.numpy(), name=cid)
    seq_path = seq.save(folder / f"{cid}.npz")
    video = folder / f"{cid}.mp4"
    if not video.exists():
        try:
            render_comparison_video(seq, video, views=("front", "side"))
        except SkinfreeError:  # no ffmpeg: fall back to a GIF
            video = render_comparison_video(seq, video.with_suffix(".gif"), views=("front", "side"))
    glb = folder / f"{cid}.glb"
    if not glb.exists():
        export_glb(seq, glb, with_body=True)
    return {"animation": str(video), "glb": str(glb), "sequence": str(seq_path)}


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
