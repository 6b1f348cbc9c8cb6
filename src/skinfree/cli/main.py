"""The ``skinfree`` command. User mistakes print one ``error:`` line and exit with status 2."""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from skinfree import __version__
from skinfree.cli import data_import, evaluate, motion, stages
from skinfree.errors import SkinfreeError


def _cmd_data_generate(a: argparse.Namespace) -> int:
    from skinfree.data.generate import generate
    from skinfree.data.info import format_dataset_summary, summarize

    s = generate(a.preset, a.out, garment=a.garment, jobs=a.jobs, shard=a.shard, retry_failed=a.retry_failed,
                 progress=not a.quiet, train_motions=a.train_motion, test_motions=a.test_motion,
                 val_motions=a.val_motion)
    print(f"simulated {len(s['done'])} clips in {s['seconds']:.0f} s, skipped {s['skipped']} finished, "
          f"{len(s['failed'])} failed")
    if not a.quiet:
        print(format_dataset_summary(summarize(a.out)))
    if s["failed"]:
        for c, e in s["failed"].items():
            print(f"failed: {c}: {e}", file=sys.stderr)
        return 1
    return 0


def _cmd_data_info(a: argparse.Namespace) -> int:
    import json

    from skinfree.data.info import format_dataset_summary, summarize

    s = summarize(a.dataset)
    print(json.dumps(s, indent=2) if a.json else format_dataset_summary(s))
    return 0


def _cmd_data_preview(a: argparse.Namespace) -> int:
    from skinfree.viz.preview import preview_dataset

    paths = preview_dataset(a.dataset, a.out or Path(a.dataset) / "preview", a.clip, a.frame, a.num_frames)
    for p in paths:
        print(p)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(
        prog="skinfree",
        description="Skinning-free garment animation: simulate ground truth, render position/normal images, "
        "train image-transfer networks, fuse meshes, evaluate.",
    )
    ap.add_argument("--version", action="version", version=_version())
    sub = ap.add_subparsers(dest="command", metavar="COMMAND", required=True)

    data = sub.add_parser("data", help="generate, import, inspect and preview datasets")
    dsub = data.add_subparsers(dest="data_command", metavar="SUBCOMMAND", required=True)
    g = dsub.add_parser("generate", help="simulate a dataset (resumable; --jobs, --shard)")
    g.add_argument("--preset", required=True, help="tiny | demo | benchmark | multi")
    g.add_argument("--out", required=True, type=Path, help="dataset folder (created; re-run to resume)")
    g.add_argument("--garment", help="a built-in garment (tshirt, pants, skirt, dress) or a mesh file to import")
    g.add_argument("--train-motion", action="append", metavar="MOTION",
                   help="training motion instead of the preset's (repeatable): walk_03, a built-in mocap window "
                   "like 01_01_jumps@2-4, or a .bvh / AMASS .npz / DeepMimic .txt / motion .npz file "
                   "(FILE@START-END for a window)")
    g.add_argument("--val-motion", action="append", metavar="MOTION",
                   help="validation motion instead of the preset's (repeatable; held out from training, where "
                   "settings are chosen; same forms as --train-motion)")
    g.add_argument("--test-motion", action="append", metavar="MOTION",
                   help="held-out motion instead of the preset's (repeatable; same forms as --train-motion)")
    g.add_argument("--jobs", type=int, default=1, help="clips simulated in parallel processes")
    g.add_argument("--shard", help="i/n: simulate only this machine's share of the clips (0 <= i < n)")
    g.add_argument("--retry-failed", action="store_true", help="simulate clips that failed before again")
    g.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    g.set_defaults(func=_cmd_data_generate)
    i = dsub.add_parser("info", help="print a dataset summary")
    i.add_argument("dataset", type=Path)
    i.add_argument("--json", action="store_true", help="machine-readable output")
    i.set_defaults(func=_cmd_data_info)
    pv = dsub.add_parser("preview", help="write PNGs (front and side, body + garment) of chosen frames")
    pv.add_argument("dataset", type=Path)
    pv.add_argument("--out", type=Path, help="folder for the PNGs (default DATASET/preview)")
    pv.add_argument("--clip", action="append", help="clip id (repeatable; default: all)")
    pv.add_argument("--frame", action="append", type=int, help="frame index (repeatable)")
    pv.add_argument("--num-frames", type=int, default=5, help="evenly spaced frames when --frame is not given")
    pv.set_defaults(func=_cmd_data_preview)
    data_import.register(dsub)
    stages.register(sub)
    evaluate.register(sub)
    motion.register(sub)
    return ap


def _version() -> str:
    return f"skinfree {__version__}"


def main(argv: list[str] | None = None) -> int:
    ap = build_parser()
    a = ap.parse_args(argv)
    try:
        from skinfree._warp import init_warp

        init_warp()
        return int(a.func(a) or 0)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted: finished work is kept; run the same command again to resume", file=sys.stderr)
        return 130
    except BrokenPipeError:
        os._exit(0)
