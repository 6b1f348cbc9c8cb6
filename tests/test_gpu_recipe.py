"""The GPU recipe (configs/gpu.yaml + benchmarks/gpu_check.sh), run on the CPU at tiny scale."""

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from skinfree.train.config import make_train_config

REPO = Path(__file__).resolve().parent.parent
pytestmark = pytest.mark.slow


def test_gpu_config_is_the_paper_network_in_bf16():
    cfg = make_train_config(str(REPO / "configs" / "gpu.yaml"))
    assert cfg.precision == "bf16" and cfg.device == "cuda" and cfg.render.image_size == 256
    assert cfg.model.encoder.timm_name == "vit_small_patch16_224" and cfg.model.refine.num_blocks == 4
    assert cfg.model.base == "ridge" and 2 * cfg.max_minutes <= 10


def test_gpu_check_script_runs_at_tiny_scale_on_the_cpu(tmp_path, tiny_dataset_dir):
    data = tmp_path / "data"
    shutil.copytree(tiny_dataset_dir, data, ignore=shutil.ignore_patterns("render_cache"))
    small = ["device=cpu", "iterations=2", "render.image_size=32", "model.encoder.depth=1",
             "model.refine.num_blocks=1", "model.decoder.channels=32", "batch_size=2", "val_every=2",
             "data.val_max_frames=2", "threads=1"]
    env = {**os.environ, "DATA": str(data), "OUT": str(tmp_path / "out"),
           "PYTHON": sys.executable, "SKINFREE": f"{sys.executable} -m skinfree.cli",
           "EXTRA": " ".join(f"--set {s}" for s in small), "LBS_ARGS": "--set steps=20",
           "PYTHONPATH": str(REPO / "src")}
    p = subprocess.run(["bash", str(REPO / "benchmarks" / "gpu_check.sh")], env=env, capture_output=True,
                       text=True, timeout=1200)
    assert p.returncode == 0, p.stderr[-2000:]
    out = p.stdout
    assert "device: no GPU (CPU run)" in out
    rows = [ln for ln in out.splitlines() if "RMSE" in ln]
    assert any(" ours " in r for r in rows) and any(" lbs " in r for r in rows) and "train:" in out
    cfg = (tmp_path / "out" / "run" / "config.json").read_text()
    assert '"precision": "bf16"' in cfg and '"base": "ridge"' in cfg
