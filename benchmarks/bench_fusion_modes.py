"""Fusion modes side by side on a trained run's held-out clips: the paper's Adam stages against the fast
linear solves, from exact (ground-truth) images and from the run's network images.

    .venv/bin/python benchmarks/bench_fusion_modes.py --run runs/demo/run [--every 2] [--threads N]

Per clip and mode: RMSE (mm), STED, inside-body %, fusion milliseconds per frame (first batch, so the
fast mode's one-off factorisation and SDF build are included).
"""

from __future__ import annotations

import argparse
import sys
import time

import torch

MODES = {
    "full (paper)": {},
    "fast": {"mode": "fast"},
    "fast + linear normals": {"mode": "fast", "normal_weight": 1.0},
    "fast + 50 Adam steps": {"mode": "fast", "refine_steps": 50},
}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", help="dataset (default: the run's)")
    ap.add_argument("--garment")
    ap.add_argument("--every", type=int, default=2, help="every k-th frame of each held-out clip")
    ap.add_argument("--skip", type=int, default=8, help="leave out the first frames (the ramp from rest)")
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.eval.metrics import penetration, rmse, sted
    from skinfree.fusion.fuse import FusionConfig, Fuser
    from _common import open_run
    from skinfree.fusion.synthetic import oracle_images
    from skinfree.geometry.frames import to_body_frame
    from skinfree.threads import set_threads

    try:
        set_threads(a.threads)
        gp, g = open_run(a.run, a.data, a.garment)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    ds = gp.dataset
    tpl = ds.template(g)

    faces = ds.body().faces
    clips = []
    for cid in ds.clip_ids(split="test", template=g):
        clip = ds.load_clip(cid)
        bo = ds.pose_body(clip)
        t = list(range(a.skip, clip.num_frames, a.every))
        root = bo.root_transform[t]
        gt = to_body_frame(torch.from_numpy(clip.garment_vertices[t]), root)
        with torch.no_grad():
            net = gp.predict_images(g, bo.vertices, bo.root_transform, clip.body_shape, torch.tensor(t))
        clips.append((cid, gt, to_body_frame(bo.vertices[t], root), net))
    print(f"{g}: {tpl.num_vertices} vertices, {len(clips)} held-out clips, run {a.run}")
    print(f"{'mode':<22} {'images':<8} {'clip':<34} {'RMSE mm':>8} {'STED':>7} {'inside %':>8} {'ms/frame':>9}")
    for name, kw in MODES.items():
        fu = Fuser(gp.cache.template_vertices(g), tpl.faces, gp.cache.garment_raster(g), tpl.garment_type,
                   FusionConfig(**kw))
        for src in ("exact", "network"):
            for cid, gt, bv, net in clips:
                pos, nrm = oracle_images(fu.renderer, gt, tpl.faces) if src == "exact" else (net["pos"], net["nrm"])
                t0 = time.perf_counter()
                res = fu(pos, nrm, bv, faces)
                ms = 1000 * (time.perf_counter() - t0) / len(gt)
                r = float(rmse(res.vertices, gt).mean())
                s = float(sted(res.vertices.numpy(), gt.numpy(), faces=tpl.faces))
                ins = 100 * float(penetration(res.vertices, bv, faces).fraction.mean())
                print(f"{name:<22} {src:<8} {cid[:34]:<34} {r:8.2f} {s:7.4f} {ins:8.2f} {ms:9.1f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
