"""``skinfree data import FORMAT DIR --body smpl:PATH --out DATASET``."""

from __future__ import annotations

import argparse
from pathlib import Path


def _cmd_data_import(a: argparse.Namespace) -> int:
    from skinfree.data.importers import ImportOptions, get_reader, import_dataset
    from skinfree.data.info import format_dataset_summary, summarize

    opts = ImportOptions(test=a.test, fps=a.fps, stride=a.stride, max_frames=a.max_frames,
                         template_frame=a.template_frame, up=a.up)
    s = import_dataset(get_reader(a.format), a.source, a.out, a.body, opts, progress=not a.quiet)
    print(f"imported {len(s['done'])} clips in {s['seconds']:.0f} s, skipped {s['skipped']} finished")
    if not a.quiet:
        print(format_dataset_summary(summarize(a.out)))
    return 0


def register(dsub: argparse._SubParsersAction) -> None:
    """Add ``import`` to the ``skinfree data`` sub-commands."""
    from skinfree.data.importers import READERS

    p = dsub.add_parser("import", help="convert a VTO or CLOTH3D folder into a skinfree dataset (resumable)")
    p.add_argument("format", choices=READERS, help="data set format")
    p.add_argument("source", type=Path, help="the data set's folder (VTO: its .pkl files; CLOTH3D: sequence folders)")
    p.add_argument("--body", required=True, metavar="smpl:PATH",
                   help="the SMPL model the data were simulated with: a folder holding SMPL_NEUTRAL.pkl/.npz or one "
                   "model file (smpl:/models/SMPL_FEMALE.pkl)")
    p.add_argument("--out", required=True, type=Path, help="dataset folder (created; re-run to resume)")
    p.add_argument("--test", action="append", metavar="SEQUENCE",
                   help="sequence id held out for the test split (repeatable; default: every 5th sequence)")
    p.add_argument("--fps", type=float, help="frame rate of the source (default: from the files, else 30)")
    p.add_argument("--stride", type=int, default=1, help="keep every n-th frame")
    p.add_argument("--max-frames", type=int, help="keep at most this many frames per clip")
    p.add_argument("--template-frame", type=int, default=0,
                   help="frame unposed into the garment template when the source has no rest mesh")
    p.add_argument("--up", choices=("auto", "y", "z"), default="auto", help="the data's up axis (default: detect)")
    p.add_argument("--quiet", action="store_true", help="no progress bar or summary")
    p.set_defaults(func=_cmd_data_import)
