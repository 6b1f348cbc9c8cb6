"""Baseline timings: LBS math, default-config training and prediction speed of the 3D regressors.

Run: ``.venv/bin/python benchmarks/bench_baselines.py [DATASET]`` (one thread; DATASET defaults to
the demo's, ``runs/demo/data``, else the test cache's ``tiny``). Training uses each baseline's default config, so the
"fit" figures are what ``skinfree`` users wait for; prediction is reported in frames per second.
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import torch

from _common import timeit


def main() -> None:
    torch.set_num_threads(1)
    from skinfree.baselines import get_baseline
    from skinfree.baselines.common import prepare_clips
    from skinfree.baselines.lbs import SkinnedGarment
    from skinfree.data.dataset import GarmentDataset

    repo = Path(__file__).resolve().parents[1]
    root = Path(sys.argv[1]) if len(sys.argv) > 1 else repo / "runs" / "demo" / "data"
    if not (root / "manifest.json").exists():
        root = repo / ".test-cache" / "tiny"
    ds = GarmentDataset(root)
    template = ds.template_names[0]
    clips = prepare_clips(ds, template, "train")
    frames = sum(len(c.poses) for c in clips)
    print(f"dataset {root} ({template}, {len(clips)} train clips, {frames} frames)")

    c = clips[0]
    sk = SkinnedGarment(ds.body(), ds.template(template))
    t = sk.transforms(c.body.bone_transforms, c.body_shape)
    g = torch.from_numpy(c.garment)
    v = torch.from_numpy(ds.template(template).vertices)
    n = len(c.poses)
    print(f"LBS of {v.shape[0]} vertices: {timeit(lambda: sk.pose(v, t)) / n * 1e3:.3f} ms/frame, "
          f"inverse LBS {timeit(lambda: sk.unpose(g, t)) / n * 1e3:.3f} ms/frame")

    test = ds.load_clip(ds.clip_ids("test", template)[0]) if ds.clip_ids("test", template) else ds.load_clip(c.clip_id)
    args = (test.motion.poses, test.motion.root_translation, test.body_shape)
    for name in ("lbs", "mlp3d", "gcn3d"):
        with tempfile.TemporaryDirectory() as tmp:
            m = get_baseline(name)()
            t0 = time.perf_counter()
            m.fit(ds, template, None, Path(tmp), progress=False)
            fit = time.perf_counter() - t0
            pred = timeit(lambda: m.predict(*args), repeat=3)
            print(f"{name:6s} fit (default config) {fit:6.1f} s   predict {len(args[0]) / pred:7.1f} frames/s "
                  f"(incl. posing the body)")


if __name__ == "__main__":
    main()
