"""Shared fixtures: the real anny body and a real simulated `tiny` dataset (built once per test run)."""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import pytest
import torch

torch.set_num_threads(1)

# The tiny dataset is kept between runs and completed/reused by generate() (SKINFREE_TINY=path to force one).
_CACHE = Path(os.environ.get("SKINFREE_TEST_CACHE", Path(__file__).resolve().parent.parent / ".test-cache"))


@pytest.fixture(scope="session")
def body():
    from skinfree.body import get_body

    return get_body()


@pytest.fixture(scope="session")
def tiny_dataset_dir() -> Path:
    """A real `tiny` dataset (two simulated t-shirt clips); generated on first use."""
    from skinfree.data.generate import generate
    from skinfree.errors import SkinfreeError

    forced = os.environ.get("SKINFREE_TINY")
    if forced:
        return Path(forced)
    root = _CACHE / "tiny"
    try:
        generate("tiny", root, progress=False)  # resumes; a no-op when complete
    except SkinfreeError:  # a stale dataset from another preset definition
        shutil.rmtree(root, ignore_errors=True)
        generate("tiny", root, progress=False)
    return root


@pytest.fixture(scope="session")
def tiny_dataset(tiny_dataset_dir):
    from skinfree.data.dataset import GarmentDataset

    return GarmentDataset(tiny_dataset_dir)
