"""``torchrun`` data-parallel training (gloo on CPU) matches a single process with the same global batch."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from skinfree.train import make_train_config, train
from skinfree.train.checkpoint import load_checkpoint, load_model_state
from skinfree.train.synthetic import SyntheticFrames

SCRIPT = """
import sys, torch
torch.set_num_threads(1)
from skinfree.train import make_train_config, train
from skinfree.train.synthetic import SyntheticFrames
cfg = make_train_config(None, sys.argv[2:])
train(cfg, SyntheticFrames(16, 16, templates=("a", "b")), SyntheticFrames(6, 16, templates=("a", "b"), seed=1), sys.argv[1],
      modality="pos", quiet=True)
"""


def DATA():
    return SyntheticFrames(16, 16, templates=("a", "b")), SyntheticFrames(6, 16, templates=("a", "b"), seed=1)

OVERRIDES = ["render.image_size=16", "model.encoder.patch_size=4", "model.encoder.depth=2",
             "model.encoder.embed_dim=32", "model.encoder.num_heads=2", "model.refine.num_blocks=1",
             "model.refine.num_heads=2", "model.decoder.channels=16", "model.decoder.min_channels=8",
             "model.decoder.groups=4", "model.decoder.res_blocks=1", "batch_size=4", "iterations=6",
             "val_every=3", "ckpt_every=3", "optim.warmup_steps=0", "optim.lr=1e-3", "device=cpu",
             "model.base_garment_bones=false"]  # SyntheticFrames has no body skinning to weigh by


@pytest.mark.slow
def test_torchrun_two_processes_match_one(tmp_path):
    script = tmp_path / "job.py"
    script.write_text(SCRIPT)
    torchrun = Path(sys.executable).with_name("torchrun")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONUNBUFFERED": "1"}
    # The single-process reference runs in this process (same code path, no second interpreter start).
    torch.set_num_threads(1)
    cfg = make_train_config(None, OVERRIDES)
    train(cfg, *DATA(), tmp_path / "one", modality="pos", quiet=True)
    multi = subprocess.run([str(torchrun), "--standalone", "--nproc_per_node=2", str(script),
                            str(tmp_path / "two"), *OVERRIDES], env=env, capture_output=True, text=True,
                           timeout=120)
    assert multi.returncode == 0, multi.stderr[-3000:]
    a = load_model_state(tmp_path / "one" / "pos" / "model.safetensors")[0]
    b = load_model_state(tmp_path / "two" / "pos" / "model.safetensors")[0]
    assert a.keys() == b.keys()
    moved = max(float((a[k] - b[k]).abs().max()) for k in a)
    assert moved < 1e-5, moved
    # The runs really trained (weights moved from their shared initial values) and agree on validation.
    sa, sb = load_checkpoint(tmp_path / "one" / "pos")[2], load_checkpoint(tmp_path / "two" / "pos")[2]
    assert sb["world_size"] == 2 and sa["world_size"] == 1
    assert abs(sa["history"][-1]["mae"] - sb["history"][-1]["mae"]) < 1e-5
    assert sa["history"][-1]["mae"] < sa["history"][-1]["baseline_mae"]
    assert torch.tensor([h["frames"] for h in sb["history"]]).eq(6).all()
