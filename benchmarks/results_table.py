"""Markdown tables of a benchmark's figures, for the README: from ``docs/results/benchmark.json`` (or a
benchmark's ``results.json``), one table per metric with a row per method and a column per garment, the
best figure of each column in bold.

    .venv/bin/python benchmarks/results_table.py docs/results/benchmark.json [--metrics rmse_mm sted]
        [--methods ours lbs ...]

Several files are merged first (runs of ``skinfree benchmark`` made one garment at a time, each on its own
dataset); ``--write OUT`` saves the merge in the ``docs/results/benchmark.json`` format, with one entry per source
under ``runs`` and, with ``--previous FILE``, that file's document under ``previous``:

    .venv/bin/python benchmarks/results_table.py runs/b_*/results.json --write docs/results/benchmark.json \
        --commit abc1234 --previous docs/results/benchmark.json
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


def merge(docs: list[dict], commit: str | None = None) -> dict:
    """One document of several ``results.json`` (or merged) documents. A method's figures on a garment may
    come from one source only, unless they are the same figures (the same run seen twice)."""
    methods: dict[str, dict] = {}
    runs = []
    for doc in docs:
        for name, per_garment in doc["methods"].items():
            row = methods.setdefault(name, {})
            for g, figs in per_garment.items():
                if g in row and row[g] != figs:
                    raise ValueError(f"method {name!r} on garment {g!r} comes from two runs with different figures")
                row[g] = figs
        for run in doc.get("runs") or [{"command": doc.get("command"), "commit": doc.get("commit"),
                                        "methods": sorted(doc["methods"]),
                                        "garments": sorted({g for v in doc["methods"].values() for g in v})}]:
            runs.append({**run, "commit": run.get("commit") or commit})
    cmds = [r["command"] for r in runs if r.get("command")]
    commits = {r["commit"] for r in runs}
    return {"command": " ; ".join(cmds), "commit": commits.pop() if len(commits) == 1 else commit,
            "methods": {n: dict(sorted(v.items())) for n, v in sorted(methods.items())}, "runs": runs}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", help="results files (several are merged)")
    ap.add_argument("--metrics", nargs="+", default=["rmse_mm", "hausdorff_mm", "sted", "inside_pct"])
    ap.add_argument("--methods", nargs="+", help="rows, in this order (default: all)")
    ap.add_argument("--write", metavar="OUT", help="save the merged document here")
    ap.add_argument("--commit", help="commit of sources that record none (a run from a copy of src/)")
    ap.add_argument("--previous", metavar="FILE", help="a document to keep under 'previous' in OUT")
    a = ap.parse_args()
    docs = []
    for path in [*a.results, *([a.previous] if a.previous else [])]:
        try:
            with open(path) as fh:
                docs.append(json.load(fh))
            docs[-1]["methods"].items()
        except (OSError, ValueError, KeyError, AttributeError) as e:
            print(f"error: cannot read {path}: {e}", file=sys.stderr)
            return 2
    previous = docs.pop() if a.previous else None
    try:
        doc = merge(docs, a.commit) if len(docs) > 1 or a.write else docs[0]
    except (ValueError, KeyError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if a.write:
        if previous is not None:
            doc["previous"] = previous
        with open(a.write, "w") as fh:
            json.dump(doc, fh, indent=2)
            fh.write("\n")
    methods = doc["methods"]
    names = a.methods or list(methods)
    for m in a.metrics:
        print(table(methods, m, names) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
