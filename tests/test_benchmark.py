"""`skinfree benchmark` end to end on the tiny dataset: every stage, the report, resume and invalidation."""

import json

import numpy as np
import pytest

from skinfree.errors import SkinfreeError

_TRAIN = ["batch_size=2", "data.train_max_frames=4", "data.val_split=null", "ckpt_every=1"]


def _cfg(data, iterations=3, fusion_ablation=True):
    from skinfree.pipeline.benchmark import BenchmarkConfig

    return BenchmarkConfig(data=str(data), methods=["ours", "lbs", "mlp3d"], iterations=iterations,
                           train_overrides=list(_TRAIN), baseline_overrides=["lbs.steps=30", "mlp3d.steps=30"],
                           fusion_ablation=fusion_ablation, images=False)


@pytest.mark.slow
def test_benchmark_runs_resumes_and_invalidates(tmp_path, tiny_dataset_dir):
    from skinfree.pipeline.benchmark import run_benchmark
    from skinfree.eval.methods import prediction_path

    out = tmp_path / "bench"
    s = run_benchmark(out, _cfg(tiny_dataset_dir), jobs=1, threads=1, progress=False)
    md = (out / "report" / "report.md").read_text()
    labels = ["skinfree (ours)", "LBS + displacement", "3D MLP"]
    for lab in labels + ["Table 1/2", "Table 4 (right)", "skinfree (ours) [init]", "skinfree (ours) [full]"]:
        assert lab in md, lab
    m = s["metrics"]["tshirt"]
    for lab in labels:
        assert np.isfinite(m[lab]["rmse_mm"]) and 0 < m[lab]["rmse_mm"] < 200, lab
    run = out / "models" / "tshirt" / "ours"
    assert json.loads((run / "config.json").read_text())["data"]["templates"] == ["tshirt"]
    assert json.loads((run / "pos" / "state.json").read_text())["step"] == 3
    assert (out / "models" / "tshirt" / "lbs" / "baseline.json").exists()
    res = json.loads((out / "results.json").read_text())  # the docs/results/benchmark.json format
    assert {"ours", "lbs", "mlp3d", "ours[init]", "ours[full]", "base_only"} <= set(res["methods"])
    assert "base only (no network)" in md
    assert "validation" not in res  # the tiny preset simulates no validation clip
    assert res["methods"]["lbs"]["tshirt"]["rmse_mm"] == m["LBS + displacement"]["rmse_mm"]
    assert res["methods"]["ours"]["tshirt"]["train_minutes"] > 0
    assert set(res["methods"]["ours"]["tshirt"]) == {"rmse_mm", "hausdorff_mm", "sted", "inside_pct", "normal_err_deg",
                                                     "wrinkle_ratio", "train_minutes"}
    assert 0 <= res["methods"]["base_only"]["tshirt"]["normal_err_deg"] < 90

    cid = "tshirt__s0__armraise_01"
    stamp = {lab: prediction_path(out / "report", lab, cid).stat().st_mtime_ns for lab in labels}
    model_stamp = (out / "models" / "tshirt" / "lbs" / "baseline.json").stat().st_mtime_ns
    s2 = run_benchmark(out, _cfg(tiny_dataset_dir), jobs=1, threads=1, progress=False)  # all done: reused
    assert s2["metrics"] == s["metrics"]
    assert {lab: prediction_path(out / "report", lab, cid).stat().st_mtime_ns for lab in labels} == stamp
    assert (out / "models" / "tshirt" / "lbs" / "baseline.json").stat().st_mtime_ns == model_stamp
    from skinfree.pipeline.benchmark import _train_unit  # a kept model adds nothing to its training minutes

    assert _train_unit("lbs", "tshirt", str(tiny_dataset_dir), str(out / "models" / "tshirt" / "lbs"),
                       _cfg(tiny_dataset_dir)) == 0.0

    # more iterations: our networks continue training and only their predictions are redone
    s3 = run_benchmark(out, _cfg(tiny_dataset_dir, iterations=4, fusion_ablation=False), jobs=1, threads=1,
                       progress=False)
    assert json.loads((run / "nrm" / "state.json").read_text())["step"] == 4
    assert prediction_path(out / "report", labels[0], cid).stat().st_mtime_ns != stamp[labels[0]]
    for lab in labels[1:]:
        assert prediction_path(out / "report", lab, cid).stat().st_mtime_ns == stamp[lab]
        assert s3["metrics"]["tshirt"][lab] == s["metrics"]["tshirt"][lab]

    # another network setting: the run is not reused but set aside and trained again
    cfg4 = _cfg(tiny_dataset_dir, iterations=4, fusion_ablation=False)
    cfg4.train_overrides.append("model.base_kernel=0")
    run_benchmark(out, cfg4, jobs=1, threads=1, progress=False)
    assert json.loads((run / "config.json").read_text())["model"]["base_kernel"] == 0
    assert json.loads((run.with_name("ours.stale") / "config.json").read_text())["model"]["base_kernel"] == 10
    assert json.loads((run / "pos" / "state.json").read_text())["step"] == 4


def test_benchmark_refuses_bad_settings(tmp_path, tiny_dataset_dir):
    from skinfree.pipeline.benchmark import BenchmarkConfig, run_benchmark

    with pytest.raises(SkinfreeError, match="unknown benchmark method"):
        run_benchmark(tmp_path, BenchmarkConfig(data=str(tiny_dataset_dir), methods=["nope"]), progress=False)
    with pytest.raises(SkinfreeError, match="no garment 'dress'"):
        run_benchmark(tmp_path, BenchmarkConfig(data=str(tiny_dataset_dir), garments=["dress"]), progress=False)
    with pytest.raises(SkinfreeError, match="NAME.key=value"):
        run_benchmark(tmp_path, BenchmarkConfig(data=str(tiny_dataset_dir), baseline_overrides=["steps=3"]),
                      progress=False)


def test_evaluate_merges_one_folder_per_garment(tmp_path):
    from pathlib import Path

    from skinfree.eval.methods import Method, merge_methods

    a = Method("lbs", "baseline", Path("a"), "lbs", templates=["tshirt"])
    b = Method("lbs", "baseline", Path("b"), "lbs", templates=["dress"])
    (m,) = merge_methods([a, b])
    assert m.folder("tshirt") == Path("a") and m.folder("dress") == Path("b") and not m.covers("pants")
    with pytest.raises(SkinfreeError, match="no model for garment"):
        m.folder("pants")
    with pytest.raises(SkinfreeError, match="both cover"):
        merge_methods([a, Method("lbs", "baseline", Path("c"), "lbs", templates=["tshirt"])])
    with pytest.raises(SkinfreeError, match="different kinds"):
        merge_methods([a, Method("lbs", "ours", Path("d"), "ours", templates=["dress"])])


def test_training_data_restricted_to_garments(tiny_dataset_dir):
    from skinfree.render.config import RenderConfig
    from skinfree.train.data import build_frame_datasets

    train, val = build_frame_datasets(tiny_dataset_dir, RenderConfig(image_size=32), "test", ["tshirt"])
    assert len(train) == 16 and len(val) == 16
    with pytest.raises(SkinfreeError, match="data.templates names"):
        build_frame_datasets(tiny_dataset_dir, RenderConfig(image_size=32), "test", ["dress"])


def test_prediction_fingerprint_follows_model_and_fusion_settings(tmp_path, monkeypatch):
    """Cached predictions are redone when the model or the fusion settings behind them change."""
    from skinfree.pipeline.benchmark import fingerprint
    from skinfree.fusion.fuse import DEFAULT_PRESET, PRESETS

    folder = tmp_path / "lbs"
    folder.mkdir()
    assert fingerprint(folder) is None  # unfinished
    (folder / "baseline.json").write_text('{"digest": "a"}')
    assert fingerprint(folder) == fingerprint(folder, "init")  # a baseline's file holds its fusion settings
    (folder / "baseline.json").unlink()
    folder = tmp_path / "ours"
    for m in ("pos", "nrm"):
        (folder / m).mkdir(parents=True)
        (folder / m / "state.json").write_text('{"step": 3}')
    full = fingerprint(folder)
    assert full == fingerprint(folder, DEFAULT_PRESET) and full != fingerprint(folder, "init")
    assert fingerprint(folder, "full") != fingerprint(folder, "fast")
    monkeypatch.setitem(PRESETS, DEFAULT_PRESET, {**PRESETS[DEFAULT_PRESET], "lsq_mu": 0.5})
    assert fingerprint(folder) != full  # a changed fusion default
    monkeypatch.undo()
    assert fingerprint(folder) == full
    (folder / "pos" / "state.json").write_text('{"step": 4}')
    assert fingerprint(folder) != full  # a retrained model


def test_results_carry_the_validation_rows_and_the_bases_alone(tmp_path):
    from skinfree.eval.methods import BASE_ONLY_LABEL, Method, base_only_method
    from skinfree.pipeline.benchmark import METHODS, write_results

    row = {"rmse_mm": 10.0, "hausdorff_mm": 30.0, "sted": 0.05, "inside_pct": 0.1, "normal_err_deg": 7.5,
           "wrinkle_ratio": 0.9}
    ours = Method(METHODS["ours"].label, "ours", tmp_path, "ours")
    test = {"tshirt": {ours.label: row, BASE_ONLY_LABEL: {**row, "rmse_mm": 11.0}}}
    val = {"tshirt": {ours.label: {**row, "rmse_mm": 9.0}, BASE_ONLY_LABEL: {**row, "rmse_mm": 9.5}}}
    doc = write_results(tmp_path / "r.json", test, [METHODS["ours"]], {}, [ours, base_only_method(ours)], val)
    assert doc["methods"]["base_only"]["tshirt"]["rmse_mm"] == 11.0
    assert doc["validation"]["ours"]["tshirt"]["rmse_mm"] == 9.0
    assert doc["validation"]["base_only"]["tshirt"]["normal_err_deg"] == 7.5
    assert json.loads((tmp_path / "r.json").read_text()) == doc


def test_failed_clips_are_refused_or_left_out_by_name(tmp_path, tiny_dataset_dir):
    import shutil

    from skinfree.data.dataset import GarmentDataset
    from skinfree.pipeline.benchmark import BenchmarkConfig, _check_garments, run_benchmark, write_results

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset_dir, root, ignore=shutil.ignore_patterns("render_cache"))
    ds = GarmentDataset(root)
    cid = sorted(ds.planned_clips)[0]
    ds.clip_path(cid).unlink()
    with pytest.raises(SkinfreeError, match="not simulated yet"):  # neither done nor failed: generate finishes it
        _check_garments(ds, ["tshirt"], skip_failed=True)
    ds.failed_path(cid).write_text(json.dumps({"clip": cid, "error": "garment exploded at frame 3"}))
    with pytest.raises(SkinfreeError, match=r"1 of the 2 clips of 'tshirt' .* failed to simulate .*exploded at "
                                            r"frame 3\); --skip-failed"):
        run_benchmark(tmp_path / "b", BenchmarkConfig(data=str(root), methods=["ours"]), progress=False)
    garments, failed = _check_garments(ds, ["tshirt"], skip_failed=True)
    assert garments == ["tshirt"] and failed == {cid: "garment exploded at frame 3"}
    doc = write_results(tmp_path / "r.json", {}, [], {}, failed_clips=failed)
    assert doc["failed_clips"] == failed
