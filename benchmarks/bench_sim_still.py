"""How still does the simulated cloth hang on a motionless body? A floor under every method's error.

    .venv/bin/python benchmarks/bench_sim_still.py --data data/b_skirt [--clip skirt__s0__armraise_00] \
        [--frames 45] [--set air_damping=10 --set iterations=10 --set air_damping=0,tri_ka=0 ...] [--threads 2]

The clip's body is held at its first frame for ``--frames`` frames and its garment simulated from the dataset's
template with the settings its clips had, the garment's own included (each ``--set KEY=VALUE[,KEY=VALUE]``
overrides :class:`SimConfig` fields; one run per ``--set`` plus one with none). A cloth on a still body should come
to rest.
Printed per run: the RMS distance in mm of the last two thirds of the frames from their mean shape (what no method
that sees only the body can predict on such frames: the best prediction is that mean), the mean step between
frames in mm, and how far frame 0 lies from the stored clip's frame 0 (0 for the dataset's own settings: the run
repeats the clip's start).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--clip", help="a finished clip of the dataset, whose body's first frame is held "
                                   "(default: the first finished one)")
    ap.add_argument("--frames", type=int, default=45)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="SimConfig fields for one more run, e.g. air_damping=10 or air_damping=0,tri_ka=0 "
                         "(repeatable)")
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()

    from skinfree.body import get_body
    from skinfree.config import apply_overrides, config_from_dict
    from skinfree.data.dataset import GarmentDataset
    from skinfree.data.generate import clip_motion, collision_faces
    from skinfree.errors import SimulationFailed, SkinfreeError
    from skinfree.sim.cloth import SimConfig, simulate
    from skinfree.threads import set_threads

    set_threads(a.threads)
    try:
        if a.frames < 6:
            raise SkinfreeError(f"--frames must be at least 6, got {a.frames}")
        ds = GarmentDataset(a.data)
        if a.clip is None:
            a.clip = next((c for c in sorted(ds.planned_clips) if ds.clip_path(c).exists()), None)
            if a.clip is None:
                raise SkinfreeError(f"no finished clip in {a.data}")
        if a.clip not in ds.planned_clips or not ds.clip_path(a.clip).exists():
            raise SkinfreeError(f"no finished clip {a.clip!r} in {a.data}")
        own = ds.sim_settings(ds.planned_clips[a.clip]["template"])
        runs = [(label, config_from_dict(SimConfig, apply_overrides(dict(own), over)))
                for label, over in [("the dataset's settings", [])] + [(spec, spec.split(",")) for spec in a.set]]
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    body = get_body(ds.manifest["body"])
    info = ds.planned_clips[a.clip]
    motion = clip_motion(info, body)
    posed = body.forward(torch.from_numpy(motion.poses[:1]), torch.from_numpy(motion.root_translation[:1]),
                         ds.body_shape(info["shape_id"]))
    still = np.repeat(posed.vertices.numpy(), a.frames, 0)
    tpl = ds.template(info["template"])
    stored0 = np.load(ds.clip_path(a.clip))["garment_vertices"][0].astype(np.float64)
    late = slice(a.frames // 3, None)
    for label, cfg in runs:
        try:
            t0 = time.perf_counter()
            res = simulate(tpl, still, body.faces.numpy(), motion.fps, cfg, name=a.clip,
                           root_translation=np.zeros((a.frames, 3), np.float32),
                           collision_faces=collision_faces(body, cfg))
        except SimulationFailed as e:
            print(f"{label}: failed ({e})", flush=True)
            continue
        g = res.vertices.astype(np.float64)
        mean = g[late].mean(0)
        dev = np.sqrt(((g[late] - mean) ** 2).sum(-1).mean(-1)) * 1000
        step = np.sqrt(((g[1:] - g[:-1]) ** 2).sum(-1).mean(-1))[late] * 1000
        start = np.sqrt(((g[0] - stored0) ** 2).sum(-1).mean()) * 1000
        print(f"{label}: {time.perf_counter() - t0:.0f} s; motion on the still body: {dev.mean():.2f} mm RMS from "
              f"its mean shape (max {dev.max():.2f}), {step.mean():.2f} mm per frame; frame 0 {start:.2f} mm from "
              f"the stored clip's", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
