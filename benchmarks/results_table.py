"""Markdown tables of the measured figures, for the README and docs/results.md, from ``docs/results/*.json``.

    .venv/bin/python benchmarks/results_table.py --markdown          # the README's tables, as generated
    .venv/bin/python benchmarks/results_table.py --update-readme     # rewrite them in README.md, docs/results.md
    .venv/bin/python benchmarks/results_table.py --check             # exit 1 if a document's tables drifted
    .venv/bin/python benchmarks/results_table.py docs/results/benchmark.json [--metrics rmse_mm sted]
        [--methods ours lbs ...]                                     # one table per metric of any results file

A document's generated tables sit between marker comments::

    <!-- results:benchmark metrics=rmse_mm,sted layout=wide -->
    ...generated; do not edit...
    <!-- /results -->

``benchmark`` names ``docs/results/benchmark.json``. Options: ``metrics=`` (default: every metric the file holds,
known ones first, in the order of :data:`METRICS`; unknown ones by their key), ``methods=`` (rows, in this order;
default: every method the file holds, known ones in the order of :data:`METHOD_ORDER`, then the others),
``layout=`` ``wide`` (one table, a column per metric and garment) or ``per-metric`` (one table per metric, a column
per garment; the default), ``sections=`` (``test``, ``validation``: which splits of the file; default: those it
holds); for table documents ``rows=KEY:VALUE,...`` (only the rows whose KEY is one of those VALUEs). Three shapes of file are laid out:

- a benchmark document (``skinfree benchmark``'s ``results.json``, ``docs/results/benchmark.json``): ``methods``
  → method → garment → metric → value, optionally ``validation`` in the same shape (or ``validation.methods``);
- a document of several runs (``runs``: a list of ``{"command", "methods"}``): one wide table per run;
- a table document (``columns``: ``[[key, title, digits], ...]``, ``rows``: a list of ``{key: value}``, optionally
  ``"bold": [keys]`` per row), e.g. the demo's, the speed and the realism figures.

A missing value shows as "—". In method tables the best figure of each column is bold (lowest, for the metrics
that :data:`METRICS` says are better lower).

Several results files are merged first (runs of ``skinfree benchmark`` made one garment at a time, each on its own
dataset); ``--write OUT`` saves the merge in the ``docs/results/benchmark.json`` format, with one entry per source
under ``runs`` and, with ``--previous FILE``, that file's document under ``previous``:

    .venv/bin/python benchmarks/results_table.py runs/b_*/results.json --write docs/results/benchmark.json \
        --commit abc1234 --previous docs/results/benchmark.json
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
RESULTS = REPO / "docs" / "results"
DOCUMENTS = ("README.md", "docs/results.md")

#: known metrics: key -> (title, digits, best): best "min" bolds the lowest figure of a column, None bolds nothing
METRICS: dict[str, tuple[str, int, str | None]] = {
    "rmse_mm": ("RMSE (mm)", 2, "min"),
    "hausdorff_mm": ("Hausdorff (mm)", 2, "min"),
    "sted": ("STED", 4, "min"),
    "inside_pct": ("inside body %", 2, "min"),
    "normal_err_deg": ("normal error (°)", 2, "min"),
    "wrinkle_ratio": ("wrinkle ratio", 2, None),
    "train_minutes": ("training min", 1, None),
}
#: short metric titles for the wide layout's columns (``GARMENT TITLE``)
SHORT = {"rmse_mm": "RMSE", "hausdorff_mm": "Hausdorff", "sted": "STED", "inside_pct": "inside %",
         "normal_err_deg": "normal °", "wrinkle_ratio": "wrinkles", "train_minutes": "train min"}
#: known methods, in the order rows take; titles as the benchmark's report writes them
METHOD_TITLES: dict[str, str] = {
    "ours": "skinfree (ours)",
    "garment_bones": "ridge base on the garment's bones",
    "base_only": "ridge base alone (no network)",
    "template_base": "w/o ridge base (the paper's template base)",
    "no_garment_bones": "ridge base on every body pixel",
    "components_32": "ridge base on 32 components",
    "no_history": "w/o motion history",
    "no_kernel": "w/o kernel (linear anchored ridge base)",
    "no_anchor": "w/o kernel or pixel anchor (plain ridge base)",
    "no_anchor_gain": "anchor without gain",
    "anchor_gain_all": "anchor gain on every garment",
    "anchor_gain": "anchor gain on every garment",
    "no_body_attn": "w/o Body Attn.",
    "resnet_encoder": "ResNet Encoder",
    "lbs": "LBS + displacement",
    "it_lbs": "IT + LBS",
    "lbs_it": "LBS + IT",
    "it_lbs_base": "IT + LBS, our base",
    "lbs_it_base": "LBS + IT, our base",
    "mlp3d": "3D MLP",
    "gcn3d": "3D GCN",
    "auto_uv": "Auto-UV",
}
METHOD_ORDER = list(METHOD_TITLES)
GARMENT_TITLES = {"tshirt": "t-shirt"}
SECTION_TITLES = {"test": "held-out test clips", "validation": "validation clips"}
MISSING = "—"
REGION = re.compile(r"<!-- results:(?P<name>[\w.-]+)(?P<opts>[^>]*?)\s*-->\n(?P<body>.*?)<!-- /results -->", re.S)


def _fmt(v, digits: int) -> str:
    if v is None:
        return MISSING
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return str(v)
    return f"{v:.{digits}f}"


def metric_info(metric: str) -> tuple[str, int, str | None]:
    """(title, digits, best) of a metric; an unknown one is titled by its key, 2 digits, nothing bold."""
    return METRICS.get(metric, (metric, 2, None))


def method_title(name: str) -> str:
    return METHOD_TITLES.get(name, name)


def order_methods(names) -> list[str]:
    """Known methods in :data:`METHOD_ORDER`, then the others in the order given."""
    names = list(dict.fromkeys(names))
    return [n for n in METHOD_ORDER if n in names] + [n for n in names if n not in METHOD_TITLES]


def metrics_of(methods: dict) -> list[str]:
    """Every metric the methods hold: known ones in :data:`METRICS` order, then the others sorted."""
    found = {m for per_garment in methods.values() for figs in per_garment.values() for m in figs}
    return [m for m in METRICS if m in found] + sorted(found - set(METRICS))


def garments_of(methods: dict, names: list[str]) -> list[str]:
    return sorted({g for n in names for g in methods.get(n, {})})


def _best(vals: list, rule: str | None, digits: int) -> str | None:
    """The printed best figure of a column (ties at the printed digits are all best), or None."""
    nums = [v for v in vals if isinstance(v, (int, float)) and not isinstance(v, bool)]
    return _fmt(min(nums), digits) if rule == "min" and nums else None


def _cell(v, digits: int, best: str | None) -> str:
    s = _fmt(v, digits)
    return f"**{s}**" if v is not None and s == best else s


def table(methods: dict, metric: str, names: list[str], titles: bool = False) -> str:
    """One metric: a row per method (``names``, those the document holds), a column per garment, the best bold."""
    garments = garments_of(methods, names)
    title, digits, rule = metric_info(metric)
    rows = [n for n in names if n in methods]
    vals = {n: [methods[n].get(g, {}).get(metric) for g in garments] for n in rows}
    best = [_best([vals[n][i] for n in rows], rule, digits) for i in range(len(garments))]
    lines = [f"| {title} | " + " | ".join(GARMENT_TITLES.get(g, g) if titles else g for g in garments) + " |",
             "|---|" + "---|" * len(garments)]
    for n in rows:
        cells = [_cell(v, digits, best[i]) for i, v in enumerate(vals[n])]
        lines.append(f"| {method_title(n) if titles else n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def wide_table(methods: dict, metrics: list[str], names: list[str]) -> str:
    """Every metric in one table: a column per metric and garment (garment first when there are several)."""
    garments = garments_of(methods, names)
    rows = [n for n in names if n in methods]
    cols = [(m, g) for m in metrics for g in garments]
    one = len(garments) == 1
    head = [metric_info(m)[0] if one else f"{GARMENT_TITLES.get(g, g)} {SHORT.get(m, m)}" for m, g in cols]
    lines = ["| Method | " + " | ".join(head) + " |", "|---|" + "---|" * len(cols)]
    vals = {n: [methods[n].get(g, {}).get(m) for m, g in cols] for n in rows}
    best = [_best([vals[n][i] for n in rows], metric_info(m)[2], metric_info(m)[1]) for i, (m, _) in enumerate(cols)]
    for n in rows:
        cells = [_cell(v, metric_info(m)[1], best[i]) for i, ((m, _), v) in enumerate(zip(cols, vals[n]))]
        lines.append(f"| {method_title(n)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def sections_of(doc: dict) -> dict[str, dict]:
    """{split: methods} of a benchmark document: ``test`` (its ``methods``) and ``validation`` where it has one."""
    out = {"test": doc.get("methods") or {}}
    val = doc.get("validation")
    if isinstance(val, dict):
        val = val["methods"] if isinstance(val.get("methods"), dict) else val
        if all(isinstance(v, dict) and all(isinstance(x, dict) for x in v.values()) for v in val.values()):
            out["validation"] = val  # method -> garment -> metric, as the test split's
    return {k: v for k, v in out.items() if v}


def method_tables(methods: dict, opts: dict) -> str:
    names = opts.get("methods") or order_methods(methods)
    metrics = opts.get("metrics") or metrics_of(methods)
    if opts.get("layout", "per-metric") == "wide":
        return wide_table(methods, metrics, names)
    return "\n\n".join(table(methods, m, names, titles=True) for m in metrics)


def row_table(doc: dict, where: list[str] | None = None) -> str:
    """A table document: ``columns`` [[key, title, digits]...] and ``rows`` [{key: value, "bold": [keys]}];
    ``where`` (``["KEY:VALUE", ...]``) keeps the rows whose KEY is one of the VALUEs."""
    keep: dict[str, set] = {}
    for w in where or []:
        k, _, v = w.partition(":")
        keep.setdefault(k, set()).add(v)
    cols = [(c[0], c[1], c[2] if len(c) > 2 else 2) for c in doc["columns"]]
    lines = ["| " + " | ".join(t for _, t, _ in cols) + " |", "|" + "---|" * len(cols)]
    for r in doc["rows"]:
        if any(str(r.get(k)) not in vals for k, vals in keep.items()):
            continue
        bold = set(r.get("bold", ()))
        cells = [f"**{_fmt(r.get(k), d)}**" if k in bold else _fmt(r.get(k), d) for k, _, d in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def render(doc: dict, opts: dict | None = None) -> str:
    """The markdown of one results document, laid out by its shape (see the module docstring)."""
    opts = opts or {}
    if "columns" in doc and "rows" in doc:
        return row_table(doc, opts.get("rows"))
    if "runs" in doc and "methods" not in doc:
        parts = []
        for run in doc["runs"]:
            parts.append(f"`{run['command']}`\n\n" + method_tables(run["methods"], {"layout": "wide", **opts}))
        return "\n\n".join(parts)
    secs = sections_of(doc)
    want = opts.get("sections") or list(secs)
    shown = [s for s in want if s in secs]
    parts = []
    for s in shown:
        body = method_tables(secs[s], opts)
        parts.append(f"*{SECTION_TITLES.get(s, s)}:*\n\n{body}" if len(shown) > 1 else body)
    return "\n\n".join(parts)


def parse_opts(text: str) -> dict:
    """``metrics=a,b layout=wide`` -> {"metrics": ["a", "b"], "layout": "wide"}."""
    out: dict = {}
    for tok in text.split():
        key, sep, val = tok.partition("=")
        if not sep or key not in ("metrics", "methods", "layout", "sections", "rows"):
            raise ValueError(f"unknown results option {tok!r} (metrics=, methods=, layout=, sections=, rows=)")
        out[key] = val if key == "layout" else [v for v in val.split(",") if v]
    return out


def region_text(name: str, opts: str, results: Path = RESULTS) -> str:
    """The generated markdown of a region ``<!-- results:NAME OPTS -->``, from ``results/NAME.json``."""
    path = results / f"{name}.json"
    with open(path) as fh:
        return render(json.load(fh), parse_opts(opts))


def regions(text: str) -> list[tuple[str, str, str]]:
    """(name, options, current body) of each generated region of a document."""
    return [(m["name"], m["opts"].strip(), m["body"]) for m in REGION.finditer(text)]


def region_body(generated: str) -> str:
    """What a region holds between its two markers: the generated markdown set off by blank lines."""
    return f"\n{generated}\n\n"


def update(text: str, results: Path = RESULTS) -> str:
    """The document with every generated region rewritten from its JSON."""
    def sub(m: re.Match) -> str:
        head = m.group(0)[: m.start("body") - m.start()]
        return head + region_body(region_text(m["name"], m["opts"].strip(), results)) + "<!-- /results -->"

    return REGION.sub(sub, text)


def _merge_methods(into: dict[str, dict], methods: dict) -> None:
    for name, per_garment in methods.items():
        row = into.setdefault(name, {})
        for g, figs in per_garment.items():
            if g in row and row[g] != figs:
                raise ValueError(f"method {name!r} on garment {g!r} comes from two runs with different figures")
            row[g] = figs


def merge(docs: list[dict], commit: str | None = None) -> dict:
    """One document of several ``results.json`` (or merged) documents, their ``validation`` rows too, and under
    each run the clips it was benchmarked without (``failed_clips``). A method's figures on a garment may come
    from one source only, unless they are the same figures (the same run seen twice)."""
    methods: dict[str, dict] = {}
    validation: dict[str, dict] = {}
    runs = []
    for doc in docs:
        _merge_methods(methods, doc["methods"])
        val = doc.get("validation") or {}
        _merge_methods(validation, val.get("methods", val))
        one = {"command": doc.get("command"), "commit": doc.get("commit"), "methods": sorted(doc["methods"]),
               "garments": sorted({g for v in doc["methods"].values() for g in v})}
        if doc.get("failed_clips"):  # clips a run was benchmarked without: its figures are on the rest
            one["failed_clips"] = doc["failed_clips"]
        for run in doc.get("runs") or [one]:
            runs.append({**run, "commit": run.get("commit") or commit})
    cmds = [r["command"] for r in runs if r.get("command")]
    commits = {r["commit"] for r in runs}
    out = {"command": " ; ".join(cmds), "commit": commits.pop() if len(commits) == 1 else commit,
           "methods": {n: dict(sorted(v.items())) for n, v in sorted(methods.items())}, "runs": runs}
    if validation:
        out["validation"] = {n: dict(sorted(v.items())) for n, v in sorted(validation.items())}
    return out


def _documents(paths: list[str] | None) -> list[Path]:
    return [Path(p) for p in paths] if paths else [REPO / d for d in DOCUMENTS if (REPO / d).exists()]


def _generated(paths: list[str] | None, mode: str) -> int:
    stale = []
    for path in _documents(paths):
        text = path.read_text()
        try:
            new = update(text)
        except (OSError, ValueError, KeyError) as e:
            print(f"error: {path}: {e}", file=sys.stderr)
            return 2
        if mode == "markdown":
            for name, opts, _ in regions(new):
                print(f"<!-- results:{name}{' ' + opts if opts else ''} --> ({path.name})\n")
                print(region_text(name, opts) + "\n")
            break  # the first document only: the README's tables
        if new != text:
            stale.append(path)
            if mode == "update":
                path.write_text(new)
    if mode == "check" and stale:
        print("stale generated tables in " + ", ".join(map(str, stale))
              + " (run benchmarks/results_table.py --update-readme)", file=sys.stderr)
        return 1
    if mode == "update":
        print(f"updated: {', '.join(map(str, stale)) or 'nothing (all current)'}")
    return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="*", help="results files (several are merged)")
    ap.add_argument("--metrics", nargs="+", help="metrics, in this order (default: all the files hold)")
    ap.add_argument("--methods", nargs="+", help="rows, in this order (default: all)")
    ap.add_argument("--write", metavar="OUT", help="save the merged document here")
    ap.add_argument("--commit", help="commit of sources that record none (a run from a copy of src/)")
    ap.add_argument("--previous", metavar="FILE", help="a document to keep under 'previous' in OUT")
    mode = ap.add_mutually_exclusive_group()
    mode.add_argument("--markdown", action="store_true", help="print the README's generated tables")
    mode.add_argument("--update-readme", action="store_true",
                      help="rewrite the generated tables of README.md and docs/results.md")
    mode.add_argument("--check", action="store_true", help="exit 1 if a document's generated tables are stale")
    ap.add_argument("--doc", action="append", metavar="MD", help="documents for --markdown / --update-readme / "
                                                                 "--check (default: README.md, docs/results.md)")
    a = ap.parse_args()
    if a.markdown or a.update_readme or a.check:
        return _generated(a.doc, "markdown" if a.markdown else "update" if a.update_readme else "check")
    if not a.results:
        ap.error("name results files, or use --markdown / --update-readme / --check")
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
    for m in a.metrics or ["rmse_mm", "hausdorff_mm", "sted", "inside_pct"]:
        print(table(methods, m, names) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
