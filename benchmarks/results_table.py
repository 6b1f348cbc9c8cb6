"""Markdown tables of a benchmark's figures, for the README: from ``docs/results/benchmark.json`` (or a
benchmark's ``results.json``), one table per metric with a row per method and a column per garment, the
best figure of each column in bold.

    .venv/bin/python benchmarks/results_table.py docs/results/benchmark.json [--metrics rmse_mm sted]
        [--methods ours lbs ...]
"""

from __future__ import annotations

import argparse
import json
import sys

LABELS = {"rmse_mm": "RMSE (mm)", "hausdorff_mm": "Hausdorff (mm)", "sted": "STED", "inside_pct": "inside body %",
          "train_minutes": "training min"}


def table(methods: dict, metric: str, names: list[str]) -> str:
    garments = sorted({g for n in names for g in methods.get(n, {})})
    vals = {n: {g: methods[n].get(g, {}).get(metric) for g in garments} for n in names if n in methods}
    best = {g: min((v[g] for v in vals.values() if v[g] is not None), default=None) for g in garments}
    digits = 4 if metric == "sted" else 2
    lines = [f"| {LABELS.get(metric, metric)} | " + " | ".join(garments) + " |",
             "|---|" + "---|" * len(garments)]
    for n, row in vals.items():
        cells = []
        for g in garments:
            v = row[g]
            s = "—" if v is None else f"{v:.{digits}f}"
            cells.append(f"**{s}**" if v is not None and v == best[g] and metric != "train_minutes" else s)
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results")
    ap.add_argument("--metrics", nargs="+", default=["rmse_mm", "hausdorff_mm", "sted", "inside_pct"])
    ap.add_argument("--methods", nargs="+", help="rows, in this order (default: all)")
    a = ap.parse_args()
    try:
        with open(a.results) as fh:
            doc = json.load(fh)
        methods = doc["methods"]
    except (OSError, ValueError, KeyError) as e:
        print(f"error: cannot read {a.results}: {e}", file=sys.stderr)
        return 2
    names = a.methods or list(methods)
    for m in a.metrics:
        print(table(methods, m, names) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
