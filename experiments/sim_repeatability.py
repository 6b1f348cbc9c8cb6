"""How far the ground truth itself is fixed by the body's motion: re-simulate stored clips.

    .venv/bin/python experiments/sim_repeatability.py --data data/bench \
        --clips 'dress__s0__131_01_walk@4-5.967' dress__s0__dance_07_a135 [--perturb-mm 0.1] [--threads 1]
    .venv/bin/python experiments/sim_repeatability.py --data data/b_skirt --garment skirt --max-clips 5 \
        --settle-shift 7 14
    .venv/bin/python experiments/sim_repeatability.py --data runs/demo/data [--garment tshirt] [--max-clips 2]

Each clip (without ``--clips``: the first ``--max-clips`` test clips, of ``--garment`` if given) is simulated
again with the dataset's settings, (a) from the same template and (b) from the template moved by Gaussian noise of ``--perturb-mm`` per coordinate. Printed: the vertex RMSE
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


class Clip:
    """A stored clip of a dataset, ready to simulate again: its body's motion, template and settings."""

    def __init__(self, ds, cid: str):
        from skinfree.data.generate import clip_motion
        from skinfree.garments.fitting import refit_template
        from skinfree.sim.cloth import SimConfig

        self.cid = cid
        info = ds.planned_clips[cid]
        self.body = ds.body()
        self.cfg = SimConfig(**ds.sim_settings(info["template"]))
        shape = ds.body_shape(info["shape_id"])
        self.motion = clip_motion(info, self.body)
        self.posed = self.body.forward(torch.from_numpy(self.motion.poses),
                                       torch.from_numpy(self.motion.root_translation), shape)
        tpl = ds.template(info["template"])
        if info["shape_id"] != next(iter(ds.manifest["body_shapes"])):
            tpl = refit_template(tpl, self.body, shape)
        self.template = tpl
        self.stored = np.load(ds.clip_path(cid))["garment_vertices"].astype(np.float64)

    def simulate(self, template=None, cfg=None) -> np.ndarray:
        """(T, N, 3) float64 vertices of the clip simulated again (with another template or settings)."""
        from skinfree.data.generate import collision_faces
        from skinfree.sim.cloth import simulate

        cfg = cfg or self.cfg
        res = simulate(template or self.template, self.posed.vertices.numpy(), self.body.faces.numpy(),
                       self.motion.fps, cfg, name=self.cid, root_translation=self.motion.root_translation,
                       collision_faces=collision_faces(self.body, cfg))
        return res.vertices.astype(np.float64)


def frame_rmse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(T,) vertex RMSE mm of two (T, N, 3) runs, per frame."""
    return np.sqrt(((a - b) ** 2).sum(-1).mean(-1)) * 1000


def settle_shift(clip: Clip, shifts, on_run=None) -> dict:
    """The clip simulated once per N in ``shifts`` with N more settling frames. Returns ``rmse_mm`` (per shift:
    RMSE to the stored clip over the clip), ``stored_mm`` (the stored run's RMS distance from the runs' mean),
    ``floor_mm`` (all runs' RMS distance from their mean: what a predictor of that mean is off by), ``floor_scaled_mm``
    (times sqrt(n / (n - 1)) for n runs) and ``per_frame_mm`` (T,) that distance per frame."""
    runs, rmse = [clip.stored], []
    for n in shifts:
        c = dataclasses.replace(clip.cfg, settle_frames=clip.cfg.settle_frames + n)
        runs.append(clip.simulate(cfg=c))
        rmse.append(float(np.sqrt((frame_rmse(runs[-1], clip.stored) ** 2).mean())))
        if on_run is not None:
            on_run(n, rmse[-1])
    stack = np.stack(runs)
    dev = np.sqrt(((stack - stack.mean(0)) ** 2).sum(-1).mean(-1)) * 1000  # (runs, T)
    per_run = np.sqrt((dev ** 2).mean(1))
    k = len(runs)
    return {"rmse_mm": rmse, "stored_mm": float(per_run[0]), "floor_mm": float(np.sqrt((per_run ** 2).mean())),
            "floor_scaled_mm": float(np.sqrt((per_run ** 2).mean() * k / (k - 1))),
            "per_frame_mm": np.sqrt((dev ** 2).mean(0))}


def perturb(clip: Clip, mm: float, seed: int = 0) -> dict:
    """{"same template": (T,) RMSE mm to the stored clip, "template moved": (T,) with the template moved by Gaussian
    noise of ``mm`` per coordinate}."""
    rng = np.random.default_rng(seed)
    out = {}
    for label, eps in (("same template", 0.0), ("template moved", mm / 1000)):
        moved = clip.template.vertices + eps * rng.standard_normal(clip.template.vertices.shape)
        run = dataclasses.replace(clip.template, vertices=moved.astype(np.float32))
        out[label] = frame_rmse(clip.simulate(template=run), clip.stored)
    return out


def clips_of(ds, clips=None, garment: str | None = None, max_clips: int = 2) -> list[str]:
    """The clips to simulate again: ``clips``, or the first ``max_clips`` test clips (of ``garment``).

    Raises:
        SkinfreeError: no such finished clip.
    """
    from skinfree.errors import SkinfreeError

    if not clips:
        clips = ds.clip_ids(split="test", template=garment)[: max(0, max_clips)]
        if not clips:
            raise SkinfreeError(f"no finished test clip{' of ' + garment if garment else ''} in {ds.root}")
    unknown = [c for c in clips if c not in ds.planned_clips or not ds.clip_path(c).exists()]
    if unknown:
        raise SkinfreeError(f"no finished clip {', '.join(unknown)} in {ds.root}")
    return list(clips)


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

    from skinfree.data.dataset import GarmentDataset
    from skinfree.errors import SkinfreeError
    from skinfree.threads import set_threads

    set_threads(a.threads)
    try:
        if any(n < 1 for n in a.settle_shift):
            raise SkinfreeError(f"--settle-shift takes frame counts >= 1, got {a.settle_shift}")
        ds = GarmentDataset(a.data)
        cids = clips_of(ds, a.clips, a.garment, a.max_clips)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for cid in cids:
        clip = Clip(ds, cid)
        if a.settle_shift:
            r = settle_shift(clip, a.settle_shift, on_run=lambda n, e: print(
                f"{cid}, {n} more settling frames: RMSE to the stored clip mm {e:.2f}", flush=True))
            print(f"{cid}: the {len(a.settle_shift) + 1} runs' RMS distance from their mean, mm: stored "
                  f"{r['stored_mm']:.2f}, all {r['floor_mm']:.2f}, all x sqrt(n / (n - 1)) {r['floor_scaled_mm']:.2f}"
                  "; every 10th frame " + ", ".join(f"{x:.1f}" for x in r["per_frame_mm"][::10]), flush=True)
            continue
        for label, d in perturb(clip, a.perturb_mm, a.seed).items():
            if label == "template moved":
                label = f"template moved {a.perturb_mm:g} mm"
            every = ", ".join(f"{x:.1f}" for x in d[::10])
            print(f"{cid}, {label}: RMSE to the stored clip mm: mean {d.mean():.2f}, last {d[-1]:.2f}, "
                  f"max {d.max():.2f}; every 10th frame {every}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
