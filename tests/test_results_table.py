"""benchmarks/results_table.py: merging per-garment benchmark runs, laying out results files, and the generated
tables of the README and docs/results.md."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from results_table import merge, table  # noqa: E402


def _doc(garment: str, ours: float, lbs: float, command: str) -> dict:
    figs = lambda r: {"rmse_mm": r, "hausdorff_mm": 3 * r, "sted": r / 100, "inside_pct": 0.0, "train_minutes": 1.0}
    return {"command": command, "commit": None, "methods": {"ours": {garment: figs(ours)}, "lbs": {garment: figs(lbs)}}}


def test_merge_joins_garments_and_refuses_two_figures_for_one_cell():
    a, b = _doc("skirt", 30.0, 35.0, "run a"), _doc("dress", 44.0, 54.0, "run b")
    m = merge([a, b], commit="abc1234")
    assert m["methods"]["ours"] == {"dress": b["methods"]["ours"]["dress"], "skirt": a["methods"]["ours"]["skirt"]}
    assert m["commit"] == "abc1234" and m["command"] == "run a ; run b"
    assert [r["garments"] for r in m["runs"]] == [["skirt"], ["dress"]]
    assert merge([a, a])["methods"] == a["methods"]  # the same run twice is not a conflict
    with pytest.raises(ValueError, match="two runs"):
        merge([a, _doc("skirt", 31.0, 35.0, "run c")])
    t = table(m["methods"], "rmse_mm", ["ours", "lbs"]).splitlines()
    assert t[2] == "| ours | **44.00** | **30.00** |" and t[3] == "| lbs | 54.00 | 35.00 |"
    assert "validation" not in m  # none given, none made up
    a["validation"] = _doc("skirt", 12.0, 17.0, "")["methods"]
    b["validation"] = {"methods": _doc("dress", 20.0, 25.0, "")["methods"]}  # either shape a document holds
    v = merge([a, b])["validation"]
    assert v["ours"] == {"dress": b["validation"]["methods"]["ours"]["dress"], "skirt": a["validation"]["ours"]["skirt"]}
    b["failed_clips"] = {"dress__s0__131_03_hop@3-4.967": "garment exploded at frame 26"}
    runs = merge([a, b])["runs"]
    assert "failed_clips" not in runs[0] and runs[1]["failed_clips"] == b["failed_clips"]
    assert merge([merge([a, b])])["runs"][1]["failed_clips"] == b["failed_clips"]  # kept through a re-merge


def test_cli_writes_the_merge_with_the_previous_document(tmp_path):
    paths = []
    for i, d in enumerate([_doc("skirt", 30.0, 35.0, "run a"), _doc("dress", 44.0, 54.0, "run b")]):
        paths.append(tmp_path / f"r{i}.json")
        paths[-1].write_text(json.dumps(d))
    old = tmp_path / "old.json"
    old.write_text(json.dumps(_doc("pants", 40.0, 60.0, "old run")))
    out = tmp_path / "out.json"
    script = str(REPO / "benchmarks" / "results_table.py")
    r = subprocess.run([sys.executable, script, *map(str, paths), "--write", str(out), "--commit", "abc1234",
                        "--previous", str(old)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    doc = json.loads(out.read_text())
    assert set(doc["methods"]["ours"]) == {"dress", "skirt"} and doc["previous"]["methods"]["ours"].keys() == {"pants"}
    assert "| ours | **44.00** | **30.00** |" in r.stdout
    bad = subprocess.run([sys.executable, script, str(tmp_path / "missing.json")], capture_output=True, text=True)
    assert bad.returncode == 2 and "cannot read" in bad.stderr and "Traceback" not in bad.stderr


def test_layout_takes_whatever_methods_metrics_and_splits_the_document_holds():
    from results_table import render

    figs = {"rmse_mm": 10.0, "sted": 0.05, "normal_err_deg": 7.5, "wrinkle_ratio": 0.8, "new_metric": 3.0}
    doc = {"methods": {"gcn3d": {"skirt": dict(figs, rmse_mm=30.0)}, "ours": {"skirt": figs, "dress": figs},
                       "mystery": {"dress": {"rmse_mm": 12.0}}},
           "validation": {"methods": {"base_only": {"dress": {"rmse_mm": 9.0}}, "ours": {"dress": {"rmse_mm": 8.0}}}}}
    out = render(doc)
    assert "*held-out test clips:*" in out and "*validation clips:*" in out
    test, val = out.split("*validation clips:*")
    rmse = test.split("\n\n")[1].splitlines()  # the first metric table after the section caption
    assert rmse[0] == "| RMSE (mm) | dress | skirt |"
    assert rmse[2] == "| skinfree (ours) | **10.00** | **10.00** |"  # known methods first, in their order
    assert rmse[3] == "| 3D GCN | — | 30.00 |" and rmse[4] == "| mystery | 12.00 | — |"  # unknown: by key, last
    for title in ("| normal error (°) |", "| wrinkle ratio |", "| new_metric |"):  # unknown metric: by its key
        assert title in test
    assert "| ridge base alone (no network) | 9.00 |" in val and "| skinfree (ours) | **8.00** |" in val
    wide = render(doc, {"metrics": ["rmse_mm", "sted"], "layout": "wide", "sections": ["test"]}).splitlines()
    assert wide[0] == "| Method | dress RMSE | skirt RMSE | dress STED | skirt STED |" and "validation" not in wide


def test_generated_tables_of_the_readme_and_results_page_match_their_json():
    """README.md and docs/results.md hold exactly what benchmarks/results_table.py makes of docs/results/*.json
    (after a change of the figures: ``python benchmarks/results_table.py --update-readme``)."""
    from results_table import region_body, region_text, regions

    found = {}
    for doc in ("README.md", "docs/results.md"):
        text = (REPO / doc).read_text()
        for name, opts, body in regions(text):
            assert body == region_body(region_text(name, opts)), f"{doc}: stale table {name!r} ({opts})"
            found.setdefault(doc, []).append(name)
    readme = set(found.get("README.md", []))
    assert {"benchmark_current", "learned_transfer", "demo", "speed", "realism"} <= readme, readme
    assert {"benchmark", "benchmark_current", "learned_transfer", "demo", "speed", "realism"} <= set(
        found.get("docs/results.md", []))


def test_the_demo_table_averages_clips_and_bolds_the_best_of_each_group():
    from demo_table import rows_of

    fig = {"rmse_mm": 10.0, "hausdorff_mm": 30.0, "sted": 0.05, "inside_pct": 0.0, "normal_err_deg": 7.0,
           "wrinkle_ratio": 0.9}
    metrics = {"methods": [{"label": "ours"}, {"label": "LBS"}], "clips": {
        "tshirt__s0__walk": {"ours": fig, "LBS": {**fig, "rmse_mm": 20.0, "wrinkle_ratio": 1.05}},
        "tshirt__s0__dance": {"ours": {**fig, "rmse_mm": 6.0}, "LBS": {**fig, "rmse_mm": 5.0}}}}
    rows = rows_of(metrics, "test", per_clip=True)
    assert [(r["clips"], r["method"]) for r in rows] == [("all", "ours"), ("all", "LBS"), ("walk", "ours"),
                                                          ("walk", "LBS"), ("dance", "ours"), ("dance", "LBS")]
    assert rows[0]["rmse_mm"] == 8.0 and rows[1]["rmse_mm"] == 12.5
    assert "rmse_mm" in rows[0]["bold"] and "rmse_mm" in rows[5]["bold"] and "rmse_mm" not in rows[4].get("bold", [])
    assert "wrinkle_ratio" in rows[3]["bold"]  # 1.05 is closer to 1 than 0.9
    assert len(rows_of(metrics, "validation", per_clip=False)) == 2


def test_a_table_document_keeps_the_rows_asked_for():
    from results_table import render

    doc = {"columns": [["split", "split"], ["rmse_mm", "RMSE", 2]],
           "rows": [{"split": "validation", "rmse_mm": 1.0}, {"split": "test", "rmse_mm": 2.0}]}
    assert "1.00" in render(doc) and "2.00" in render(doc)
    only = render(doc, {"rows": ["split:test"]})
    assert "2.00" in only and "1.00" not in only
