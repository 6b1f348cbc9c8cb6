"""The demo's table document (``docs/results/demo.json``) from the reports ``skinfree demo`` and ``skinfree
evaluate --split val`` wrote, so the README's demo table is generated from what the run measured:

    .venv/bin/python benchmarks/demo_table.py --test runs/demo/report --val runs/demo/val_report \
        --write docs/results/demo.json --what "..." --machine "..."

Rows: every method over all clips of the split, then each test clip on its own; the best figure of each column
within a split and clip group is bold (lowest; the wrinkle ratio: closest to 1).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

COLUMNS = [["split", "split"], ["method", "Method"], ["clips", "clips"], ["rmse_mm", "RMSE (mm)", 2],
           ["hausdorff_mm", "Hausdorff (mm)", 2], ["sted", "STED", 4], ["inside_pct", "inside body %", 2],
           ["normal_err_deg", "normal error (°)", 2], ["wrinkle_ratio", "wrinkle ratio", 2]]
KEYS = [c[0] for c in COLUMNS[3:]]


def clip_title(cid: str) -> str:
    """``tshirt__s0__131_01_walk@4.6-5.4`` -> ``131_01_walk@4.6-5.4``."""
    return cid.split("__", 2)[-1]


def _bold(rows: list[dict]) -> None:
    for k in KEYS:
        vals = [r[k] for r in rows]
        score = [abs(v - 1) if k == "wrinkle_ratio" else v for v in vals]
        best = min(score)
        for r, s in zip(rows, score):
            if round(s, 4) == round(best, 4):
                r.setdefault("bold", []).append(k)


def rows_of(metrics: dict, split: str, per_clip: bool) -> list[dict]:
    """Table rows of one report's ``metrics.json`` (``{"methods", "clips": {clip: {method: {metric}}}}``)."""
    clips = metrics["clips"]
    groups = [("all", list(clips))] + ([(clip_title(c), [c]) for c in clips] if per_clip else [])
    out = []
    for title, ids in groups:
        rows = []
        for m in metrics["methods"]:
            label = m["label"] if isinstance(m, dict) else m
            vals = {k: float(np.mean([clips[c][label][k] for c in ids])) for k in KEYS}
            rows.append({"split": split, "method": label, "clips": title,
                         **{k: round(v, 4) for k, v in vals.items()}})
        _bold(rows)
        out += rows
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--test", required=True, help="the demo's report folder (test clips)")
    ap.add_argument("--val", help="a report folder of the same run on the validation clips")
    ap.add_argument("--write", required=True)
    ap.add_argument("--what", default="make demo")
    ap.add_argument("--machine", default="")
    a = ap.parse_args()
    rows = []
    try:
        if a.val:
            rows += rows_of(json.loads((Path(a.val) / "metrics.json").read_text()), "validation", False)
        rows += rows_of(json.loads((Path(a.test) / "metrics.json").read_text()), "test", True)
    except (OSError, ValueError, KeyError) as e:
        print(f"error: cannot read a report's metrics.json: {e}", file=sys.stderr)
        return 2
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    doc = {"what": a.what, "command": "make demo  # = skinfree demo --out runs/demo", "commit": commit or None,
           "machine": a.machine, "columns": COLUMNS, "rows": rows}
    Path(a.write).write_text(json.dumps(doc, indent=2, ensure_ascii=False) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
