"""``skinfree evaluate``, ``skinfree benchmark`` and ``skinfree view``: comparing methods and looking at results."""

from __future__ import annotations

import argparse
from dataclasses import replace
from pathlib import Path

from skinfree.pipeline.benchmark import METHODS
from skinfree.cli.common import add_run_arguments, fusion_settings
from skinfree.threads import set_threads
from skinfree.viz.viewer import DEFAULT_HOST, DEFAULT_PORT


def _cmd_evaluate(a: argparse.Namespace) -> int:
    from skinfree.eval.evaluate import summarize
    from skinfree.eval.methods import merge_methods, parse_method
    from skinfree.fusion.fuse import FusionConfig
    from skinfree.pipeline.evaluate import evaluate_and_report

    set_threads(a.threads)
    fusion = fusion_settings(a.set)
    FusionConfig.from_spec(a.fusion, fusion)  # refuse a bad setting before any prediction
    methods = [replace(m, fusion=a.fusion or m.fusion, fusion_overrides=fusion) if m.kind == "ours" else m
               for m in merge_methods([parse_method(s) for s in a.runs])]
    res, methods = evaluate_and_report(methods, a.data, a.out, fusion_ablation=a.fusion_ablation,
                                       images=not a.no_images, progress=not a.quiet, base_only=a.base_only,
                                       split=a.split)
    summary = summarize(res, methods)
    for g, ms in summary.items():
        for lab, d in ms.items():
            print(f"{g:<8} {lab:<24} RMSE {d['rmse_mm']:7.2f} mm  Hausdorff {d['hausdorff_mm']:7.2f} mm  "
                  f"STED {d['sted']:.4f}  inside {d['inside_pct']:.2f}%  normals {d['normal_err_deg']:.2f} deg  "
                  f"wrinkle ratio {d['wrinkle_ratio']:.2f}")
    print(f"report: {Path(a.out) / 'report.md'} and report.html")
    return 0


def _register_evaluate(sub: argparse._SubParsersAction) -> None:
    e = sub.add_parser("evaluate", help="evaluate runs and baselines on the test clips; write a report")
    e.add_argument("--runs", nargs="+", required=True, metavar="[LABEL=]PATH",
                   help="training runs (skinfree train) and trained baselines; repeat a label for one "
                        "folder per garment")
    e.add_argument("--data", type=Path, required=True, help="dataset folder (its test split is used)")
    e.add_argument("--split", choices=("test", "val"), default="test",
                   help="the clips evaluated: test, or val while choosing settings (default test)")
    e.add_argument("--base-only", action="store_true",
                   help="also evaluate the first run's bases alone, without the networks (what they add)")
    e.add_argument("--out", type=Path, required=True, help="report folder (resumable)")
    e.add_argument("--fusion-ablation", action="store_true",
                   help="also evaluate the first run with fusion stages switched off (Table 4, right)")
    e.add_argument("--no-images", action="store_true", help="tables and plots only")
    e.add_argument("--fusion", help="fusion preset (fast, full, init, ...) or YAML file for the training runs "
                                     "(default fast: the linear fusion; full: the paper's Adam stages)")
    e.add_argument("--set", action="append", metavar="fusion.KEY=VALUE",
                   help="fusion setting override for the training runs, e.g. fusion.lambda_c=50 (repeatable)")
    add_run_arguments(e)
    e.set_defaults(func=_cmd_evaluate)


def _cmd_benchmark(a: argparse.Namespace) -> int:
    from skinfree.pipeline.benchmark import BenchmarkConfig, format_benchmark_summary, run_benchmark

    sets = a.set or []
    cfg = BenchmarkConfig(preset=a.preset, data=str(a.data) if a.data else None,
                          methods=a.methods or list(METHODS), garments=a.garments, train_config=a.config,
                          iterations=a.iterations, train_overrides=[s for s in sets if not s.startswith("fusion.")],
                          fusion_overrides=[s for s in sets if s.startswith("fusion.")],
                          baseline_overrides=a.baseline_set or [],
                          fusion_ablation=not a.no_fusion_ablation, images=not a.no_images,
                          skip_failed=a.skip_failed)
    s = run_benchmark(a.out, cfg, jobs=a.jobs, threads=a.threads, progress=not a.quiet)
    print(format_benchmark_summary(s))
    return 0


def _register_benchmark(sub: argparse._SubParsersAction) -> None:
    b = sub.add_parser("benchmark", help="simulate, train every method, evaluate and report (resumable)",
                       description="Simulate a dataset preset, train every method on every garment, "
                       "predict the held-out clips and write the paper-style report. Re-running continues.")
    b.add_argument("--out", type=Path, default=Path("runs/benchmark"), help="benchmark folder (resumable)")
    b.add_argument("--preset", default="benchmark", help="dataset preset to simulate")
    b.add_argument("--data", type=Path, help="benchmark an existing dataset instead of simulating the preset")
    b.add_argument("--methods", nargs="+", metavar="NAME", help=f"subset of: {', '.join(METHODS)} (default all)")
    b.add_argument("--garments", nargs="+", metavar="NAME", help="subset of the dataset's garments")
    b.add_argument("--config", default="cpu", help="training config of the image-transfer networks")
    b.add_argument("--iterations", type=int, default=1200, help="steps per image-transfer network")
    b.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="training-config override; fusion.KEY=VALUE sets our model's fusion (e.g. fusion.lambda_e=50)")
    b.add_argument("--baseline-set", action="append", metavar="NAME.KEY=VALUE",
                   help="baseline setting, e.g. lbs.steps=500")
    b.add_argument("--jobs", type=int, default=2, help="worker processes")
    b.add_argument("--threads", type=int, default=None,
                   help="torch threads per worker (default: the cores not already busy, shared out)")
    b.add_argument("--no-fusion-ablation", action="store_true", help="skip the fusion-loss ablation")
    b.add_argument("--no-images", action="store_true", help="tables and plots only")
    b.add_argument("--skip-failed", action="store_true",
                   help="benchmark without the clips whose simulation failed (listed in results.json)")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=_cmd_benchmark)


def _cmd_view(a: argparse.Namespace) -> int:
    from skinfree.viz.viewer import build_viewer, resolve_inputs, serve

    seq, comp = resolve_inputs(a.target, a.compare or [], clip=a.clip, method=a.method, data=a.data)
    viewer = build_viewer(seq, comp, host=a.host, port=a.port, vmax_mm=a.vmax_mm)
    return serve(viewer)


def _register_view(sub: argparse._SubParsersAction) -> None:
    v = sub.add_parser("view", help="look at a prediction or an evaluation in 3D in the browser (viser)",
                       description="Serve an interactive 3D page: ground truth | prediction | --compare sequences "
                       "side by side, a timeline with play, per-vertex error colours (mm) and a body toggle.")
    v.add_argument("target", metavar="RUN_OR_PREDICTION",
                   help="a sequence .npz (skinfree predict), a folder of them, or an evaluation folder "
                        "(skinfree evaluate --out; a demo or benchmark folder)")
    v.add_argument("--compare", action="append", metavar="OTHER",
                   help="another sequence .npz, or a method label of the evaluation (repeatable; default for an "
                        "evaluation: the clip's best other method)")
    v.add_argument("--clip", help="clip of the evaluation, or sequence name in a folder (default: the first)")
    v.add_argument("--method", help="the evaluation's method shown next to the ground truth (default: ours)")
    v.add_argument("--data", type=Path, help="the evaluated dataset, where the evaluation does not record it")
    v.add_argument("--vmax-mm", type=float, help="top of the error colour scale (default: the largest error)")
    v.add_argument("--host", default=DEFAULT_HOST, help=f"address to serve on (default {DEFAULT_HOST}: this machine only)")
    v.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port (default {DEFAULT_PORT}; 0: any free one)")
    v.set_defaults(func=_cmd_view)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``evaluate``, ``benchmark`` and ``view`` to the ``skinfree`` parser."""
    _register_evaluate(sub)
    _register_benchmark(sub)
    _register_view(sub)
