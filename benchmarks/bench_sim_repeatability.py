"""How far the ground truth itself is fixed by the body's motion: re-simulate stored clips.

    .venv/bin/python benchmarks/bench_sim_repeatability.py --data data/bench \
        --clips 'dress__s0__131_01_walk@4-5.967' dress__s0__dance_07_a135 [--perturb-mm 0.1] [--threads 1]
    .venv/bin/python benchmarks/bench_sim_repeatability.py --data data/b_skirt --garment skirt --max-clips 5 \
        --settle-shift 7 14
    .venv/bin/python benchmarks/bench_sim_repeatability.py --data runs/demo/data [--garment tshirt] [--max-clips 2]

Each clip (without ``--clips``: the first ``--max-clips`` test clips, of ``--garment`` if given) is simulated again with the dataset's settings, (a) from the same template and
(b) from the template moved by Gaussian noise of ``--perturb-mm`` per coordinate. Printed: the vertex RMSE
in mm of each run against the stored clip, per frame (mean, last, max, every 10th frame). Cloth is chaotic:
how fast (b) drifts away says how much of a clip no method that sees only the body's motion can predict
(a predictor of the mean over such runs is off by about the runs' distance / sqrt 2).

With ``--settle-shift N..`` each clip is instead simulated again with N more settling frames at the first body
frame before the motion, once per N: the same motion, starting later in whatever the cloth does on its own at
rest (a skirt that sways on a still body starts in another phase of its sway). Printed: each run's RMSE to the
stored clip, and the RMS distance of the runs (stored one included) from their mean, per frame then over the
clip, also times sqrt(n / (n - 1)) for n runs (a mean of few runs sits closer to each of them than the mean of many
would): what a predictor of that mean, the best one that sees only the body, would be off by.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys

import numpy as np
import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--clips", nargs="+")
    ap.add_argument("--garment", help="without --clips: test clips of this garment only")
    ap.add_argument("--max-clips", type=int, default=2, help="without --clips: this many test clips")
    ap.add_argument("--perturb-mm", type=float, default=0.1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--settle-shift", type=int, nargs="+", default=[],
                    help="instead of the perturbation: one run per N with N more settling frames")
    a = ap.parse_args()

    from skinfree.body import get_body
    from skinfree.data.dataset import GarmentDataset
    from skinfree.data.generate import clip_motion, collision_faces
    from skinfree.errors import SkinfreeError
    from skinfree.garments.fitting import refit_template
    from skinfree.sim.cloth import SimConfig, simulate
    from skinfree.threads import set_threads

    set_threads(a.threads)
    try:
        ds = GarmentDataset(a.data)
        if not a.clips:
            a.clips = ds.clip_ids(split="test", template=a.garment)[: max(0, a.max_clips)]
            if not a.clips:
                raise SkinfreeError(f"no finished test clip{' of ' + a.garment if a.garment else ''} in {a.data}")
        unknown = [c for c in a.clips if c not in ds.planned_clips or not ds.clip_path(c).exists()]
        if unknown:
            raise SkinfreeError(f"no finished clip {', '.join(unknown)} in {a.data}")
        if any(n < 1 for n in a.settle_shift):
            raise SkinfreeError(f"--settle-shift takes frame counts >= 1, got {a.settle_shift}")
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    body = get_body(ds.manifest["body"])
    first_shape = next(iter(ds.manifest["body_shapes"]))
    for cid in a.clips:
        info = ds.planned_clips[cid]
        cfg = SimConfig(**ds.sim_settings(info["template"]))
        shape = ds.body_shape(info["shape_id"])
        motion = clip_motion(info, body)
        posed = body.forward(torch.from_numpy(motion.poses), torch.from_numpy(motion.root_translation), shape)
        tpl = ds.template(info["template"])
        if info["shape_id"] != first_shape:
            tpl = refit_template(tpl, body, shape)
        stored = np.load(ds.clip_path(cid))["garment_vertices"].astype(np.float64)
        if a.settle_shift:
            runs = [stored]
            for n in a.settle_shift:
                c = dataclasses.replace(cfg, settle_frames=cfg.settle_frames + n)
                res = simulate(tpl, posed.vertices.numpy(), body.faces.numpy(), motion.fps, c, name=cid,
                               root_translation=motion.root_translation, collision_faces=collision_faces(body, c))
                runs.append(res.vertices.astype(np.float64))
                d = np.sqrt(((runs[-1] - stored) ** 2).sum(-1).mean(-1)) * 1000
                print(f"{cid}, {n} more settling frames: RMSE to the stored clip mm {np.sqrt((d ** 2).mean()):.2f}",
                      flush=True)
            stack = np.stack(runs)
            dev = np.sqrt(((stack - stack.mean(0)) ** 2).sum(-1).mean(-1)) * 1000  # (runs, T)
            clip = np.sqrt((dev ** 2).mean(1))
            k = len(runs)
            print(f"{cid}: the {k} runs' RMS distance from their mean, mm: stored {clip[0]:.2f}, all "
                  f"{np.sqrt((clip ** 2).mean()):.2f}, all x sqrt(n / (n - 1)) "
                  f"{np.sqrt((clip ** 2).mean() * k / (k - 1)):.2f}"
                  "; every 10th frame "
                  + ", ".join(f"{x:.1f}" for x in np.sqrt((dev ** 2).mean(0))[::10]), flush=True)
            continue
        rng = np.random.default_rng(a.seed)
        for label, eps in (("same template", 0.0), (f"template moved {a.perturb_mm:g} mm", a.perturb_mm / 1000)):
            moved = tpl.vertices + eps * rng.standard_normal(tpl.vertices.shape)
            run = dataclasses.replace(tpl, vertices=moved.astype(np.float32))
            res = simulate(run, posed.vertices.numpy(), body.faces.numpy(), motion.fps, cfg, name=cid,
                           root_translation=motion.root_translation, collision_faces=collision_faces(body, cfg))
            d = np.sqrt(((res.vertices - stored) ** 2).sum(-1).mean(-1)) * 1000
            every = ", ".join(f"{x:.1f}" for x in d[::10])
            print(f"{cid}, {label}: RMSE to the stored clip mm: mean {d.mean():.2f}, last {d[-1]:.2f}, "
                  f"max {d.max():.2f}; every 10th frame {every}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
