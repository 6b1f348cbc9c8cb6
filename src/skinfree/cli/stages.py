"""Sub-commands of the later stages: render, train, predict, export, baseline, demo."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.cli.common import add_run_arguments, fusion_settings
from skinfree.threads import set_threads


def _cmd_render(a: argparse.Namespace) -> int:
    from skinfree.render.frame_images import render_frame_images

    for p in render_frame_images(a.dataset, a.clip, a.frame, a.out, a.image_size):
        print(p)
    return 0


def _cmd_train(a: argparse.Namespace) -> int:
    from skinfree.train.run import train_run

    config = "cpu" if a.config is None and not a.resume else a.config
    if a.threads is not None and a.threads < 1:
        raise SkinfreeError(f"--threads must be >= 1, got {a.threads}")
    sets = [*(a.set or []), *([f"threads={a.threads}"] if a.threads is not None else [])]
    run = train_run(a.out, a.data, config, sets, resume=a.resume, modality=a.modality)
    print(f"run: {run}")
    return 0


def _cmd_predict(a: argparse.Namespace) -> int:
    from skinfree.fusion.fuse import FusionConfig
    from skinfree.fusion.predict import GarmentPredictor
    from skinfree.viz.export import export_obj
    from skinfree.viz.sequence import GarmentSequence

    set_threads(a.threads)
    gp = GarmentPredictor(a.run, a.data, FusionConfig.from_spec(a.fusion, fusion_settings(a.set)),
                          precision=a.precision)
    body = gp.dataset.body()
    from skinfree.pipeline.predict import resolve_motion

    motion, gt, shape, clip_template = resolve_motion(a.motion, gp.dataset, body, a.frames, a.fps)
    template = a.template or clip_template
    if template is None:
        names = gp.dataset.template_names
        if len(names) != 1:
            raise SkinfreeError(f"the run's dataset has several garments ({', '.join(names)}): pick one with --template")
        template = names[0]
    pred = gp.predict(template, motion.poses, motion.root_translation, shape, progress=not a.quiet)
    tpl = gp.dataset.template(template)
    seq = GarmentSequence(pred.vertices, tpl.faces, motion.fps, gt, pred.body_vertices, body.faces.numpy(),
                          name=f"{template}__{motion.name}")
    out = Path(a.out)
    path = seq.save(out / f"{seq.name}.npz")
    print(path)
    if not a.no_obj:
        files = export_obj(seq, out / "obj")
        print(f"{len(files)} OBJ files in {out / 'obj'}")
    if pred.failed_frames:
        for k, why in sorted(pred.failed_frames.items()):
            print(f"warning: fusion stopped early on frame {k}: {why}")
    if gt is not None:
        from skinfree.eval.metrics import rmse

        print(f"RMSE vs simulation: {float(np.mean(rmse(pred.vertices, gt))):.2f} mm")
    return 0


def _cmd_export(a: argparse.Namespace) -> int:
    from skinfree.viz.export import export_sequence

    files = export_sequence(a.sequence, a.format, a.out, with_body=a.with_body, views=tuple(a.view or ["front"]),
                                fps=a.fps, progress=not a.quiet)
    print(files[0] if len(files) == 1 else f"{len(files)} files in {Path(files[0]).parent}")
    return 0


def _cmd_baseline(a: argparse.Namespace) -> int:
    from skinfree.baselines.registry import baseline_names, fit_baseline
    from skinfree.data.dataset import GarmentDataset

    if a.name not in baseline_names():
        raise SkinfreeError(f"unknown baseline {a.name!r} (known: {', '.join(baseline_names())})")
    template = a.template
    if template is None:
        names = GarmentDataset(a.data).template_names
        if len(names) != 1:
            raise SkinfreeError(f"the dataset has several garments ({', '.join(names)}): pick one with --template")
        template = names[0]
    print(fit_baseline(a.name, a.data, template, a.out, a.config, a.set or [], progress=not a.quiet))
    return 0


def _cmd_demo(a: argparse.Namespace) -> int:
    from skinfree.pipeline.demo import format_demo_summary, run_demo

    set_threads(a.threads)
    r = run_demo(a.out, preset=a.preset, train_minutes=a.train_minutes, jobs=a.jobs, progress=not a.quiet)
    print(format_demo_summary(r))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add the later-stage sub-commands to the ``skinfree`` parser."""
    b = sub.add_parser("baseline", help="train a baseline (lbs, mlp3d, gcn3d, it_lbs, lbs_it, it_lbs_base, "
                                        "lbs_it_base, auto_uv) on a dataset")
    b.add_argument("name", help="baseline name")
    b.add_argument("--data", type=Path, required=True, help="dataset folder (its train split is used)")
    b.add_argument("--out", type=Path, required=True, help="baseline folder (pass it to skinfree evaluate --runs)")
    b.add_argument("--template", help="garment (needed when the dataset holds several)")
    b.add_argument("--config", help="YAML file of the baseline's settings")
    b.add_argument("--set", action="append", metavar="KEY=VALUE", help="setting override")
    b.add_argument("--quiet", action="store_true")
    b.set_defaults(func=_cmd_baseline)

    d = sub.add_parser("demo", help="the whole loop on the demo dataset: simulate, train, predict, evaluate, export")
    d.add_argument("--out", type=Path, default=Path("runs/demo"))
    d.add_argument("--preset", default="demo", help="dataset preset (tiny for a quick check)")
    d.add_argument("--train-minutes", type=float, default=3.5, help="time budget per network")
    d.add_argument("--jobs", type=int, default=2, help="parallel simulation processes")
    add_run_arguments(d)
    d.set_defaults(func=_cmd_demo)

    r = sub.add_parser("render", help="write the position/normal images of one frame as PNGs + a contact sheet")
    r.add_argument("dataset", type=Path)
    r.add_argument("--clip", required=True, help="clip id (see `skinfree data info`)")
    r.add_argument("--frame", type=int, default=0)
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--image-size", "--resolution", dest="image_size", type=int, default=256,
                   help="image side in pixels (default 256, the paper's; --resolution is its former name)")
    r.set_defaults(func=_cmd_render)

    t = sub.add_parser("train", help="train the position and normal transfer networks (f_p, f_n)")
    t.add_argument("--config", help="YAML file or preset (cpu, paper); default cpu")
    t.add_argument("--data", type=Path, required=True, help="dataset folder")
    t.add_argument("--out", type=Path, required=True, help="run folder")
    t.add_argument("--set", action="append", metavar="KEY=VALUE", help="config override, e.g. iterations=500")
    t.add_argument("--resume", action="store_true", help="continue the run in --out from its checkpoints")
    t.add_argument("--modality", choices=("pos", "nrm", "both"), default="both")
    t.add_argument("--threads", type=int, default=None,
                   help="torch threads (the config's `threads`; the CPU config's is 1, measured fastest on a shared "
                        "2-core machine)")
    t.set_defaults(func=_cmd_train)

    p = sub.add_parser("predict", help="predict a garment sequence for a motion with a trained run")
    p.add_argument("--run", type=Path, required=True)
    p.add_argument("--motion", required=True,
                   help="a clip id of the run's dataset (adds ground truth), a motion .npz, or a generator name like walk_03")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--data", type=Path, help="dataset folder (default: the one the run was trained on)")
    p.add_argument("--template", help="garment (needed when the dataset holds several)")
    p.add_argument("--frames", type=int, default=60, help="frames for a generated motion")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate for a generated motion")
    p.add_argument("--fusion",
                   help="fusion preset: fast (linear solves, the default), or init, init+Le, init+Le+Lr, full (the "
                        "paper's Adam stages); or a YAML file of fusion settings")
    p.add_argument("--set", action="append", metavar="fusion.KEY=VALUE",
                   help="fusion setting override, e.g. fusion.lambda_e=50 (repeatable)")
    p.add_argument("--no-obj", action="store_true", help="write only the sequence .npz")
    p.add_argument("--precision", choices=("fp32", "bf16"), default="fp32",
                   help="the networks' precision: bf16 runs them under bfloat16 autocast (2.3-2.6x faster on "
                        "CPUs with AMX, 13x slower where it is emulated, as on AVX2-only CPUs; the ridge base stays "
                        "fp32); default fp32")
    add_run_arguments(p)
    p.set_defaults(func=_cmd_predict)

    e = sub.add_parser("export", help="export a sequence .npz as obj|ply (per frame), glb (animated), usd|abc "
                                      "(point caches), mp4|gif")
    e.add_argument("sequence", type=Path)
    e.add_argument("--format", required=True,
                   help="obj, ply, glb, usd (needs skinfree[usd]), abc (Alembic; needs skinfree[abc]), mp4 or gif")
    e.add_argument("--out", type=Path, help="output file (glb/usd/abc/mp4/gif) or folder (obj/ply)")
    e.add_argument("--with-body", action="store_true", help="include the body")
    e.add_argument("--view", action="append", choices=("front", "back", "side"), help="video view (repeatable)")
    e.add_argument("--fps", type=float, help="playback rate")
    e.add_argument("--quiet", action="store_true")
    e.set_defaults(func=_cmd_export)
