"""The newcomer's path end to end at `tiny` scale: simulate -> train -> LBS -> predict -> evaluate -> export."""

import shutil
import subprocess
import sys
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import trimesh

REPO = Path(__file__).resolve().parent.parent


@pytest.mark.slow
def test_demo_pipeline_tiny(tmp_path, tiny_dataset_dir):
    from skinfree.pipeline.demo import run_demo

    out = tmp_path / "demo"
    # reuse the test run's simulated tiny clips (generation resumes: nothing left to simulate)
    shutil.copytree(tiny_dataset_dir, out / "data", ignore=shutil.ignore_patterns("render_cache"))
    r = run_demo(out, preset="tiny", iterations=8, train_minutes=2.0, jobs=1, progress=False)
    files = {k: Path(v) for k, v in r["files"].items()}
    for k in ("report", "report_html", "animation", "glb", "sequence"):
        assert files[k].exists() and files[k].stat().st_size > 0, k
    md = files["report"].read_text()
    assert "skinfree (ours)" in md and "LBS + displacement" in md and "Table 1/2" in md
    assert list(files["images"].glob("*.png"))
    m = r["metrics"]["tshirt"]
    for lab in ("skinfree (ours)", "LBS + displacement"):
        assert np.isfinite(m[lab]["rmse_mm"]) and 0 < m[lab]["rmse_mm"] < 100
    frames = 16
    assert len(list(iio.imiter(files["animation"]))) == frames
    scene = trimesh.load(files["glb"])
    assert len(scene.geometry) == 2 * frames  # garment + body per frame
    # a re-run reuses every finished stage
    r2 = run_demo(out, preset="tiny", iterations=8, train_minutes=2.0, jobs=1, progress=False)
    assert r2["seconds"] < r["seconds"]
    assert r2["metrics"] == r["metrics"]


@pytest.mark.slow
def test_cli_help_for_every_command():
    for cmd in ("render", "train", "predict", "export", "evaluate", "demo", "baseline", "benchmark"):
        p = subprocess.run([sys.executable, "-m", "skinfree.cli", cmd, "--help"], capture_output=True, text=True,
                           env={"PYTHONPATH": str(REPO / "src"), "PATH": "/usr/bin:/bin"})
        assert p.returncode == 0 and "usage:" in p.stdout, (cmd, p.stderr)
