"""How still does the simulated cloth hang on a motionless body? A floor under every method's error.

    .venv/bin/python experiments/sim_still.py --data data/b_skirt [--clip skirt__s0__armraise_00] \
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


def still_runs(data: str, clip: str | None = None, frames: int = 45, sets=(), on_run=None) -> list[dict]:
    """One run per settings: the dataset's own, then each of ``sets`` (``"KEY=VALUE[,KEY=VALUE]"``). Each run is a
    dict: ``label``, ``failed`` (the simulator's message, or None), and for a finished run ``rms_mm`` (per frame of
    the last two thirds, its RMS distance from their mean shape, averaged), ``max_mm`` (its largest), ``step_mm``
    (the mean step between frames), ``start_mm`` (frame 0 against the stored clip's frame 0) and ``seconds``.
    ``on_run(run)`` is called as each run ends.

    Raises:
        SkinfreeError: too few frames, no such finished clip, or an unknown or ill-typed setting.
    """
    from skinfree.config import apply_overrides, config_from_dict
    from skinfree.data.dataset import GarmentDataset
    from skinfree.data.generate import clip_motion, collision_faces
    from skinfree.errors import SimulationFailed, SkinfreeError
    from skinfree.sim.cloth import SimConfig, simulate

    if frames < 6:
        raise SkinfreeError(f"--frames must be at least 6, got {frames}")
    ds = GarmentDataset(data)
    if clip is None:
        clip = next((c for c in sorted(ds.planned_clips) if ds.clip_path(c).exists()), None)
        if clip is None:
            raise SkinfreeError(f"no finished clip in {data}")
    if clip not in ds.planned_clips or not ds.clip_path(clip).exists():
        raise SkinfreeError(f"no finished clip {clip!r} in {data}")
    own = ds.sim_settings(ds.planned_clips[clip]["template"])
    runs = [(label, config_from_dict(SimConfig, apply_overrides(dict(own), over)))
            for label, over in [("the dataset's settings", [])] + [(spec, spec.split(",")) for spec in sets]]
    body = ds.body()
    info = ds.planned_clips[clip]
    motion = clip_motion(info, body)
    posed = body.forward(torch.from_numpy(motion.poses[:1]), torch.from_numpy(motion.root_translation[:1]),
                         ds.body_shape(info["shape_id"]))
    still = np.repeat(posed.vertices.numpy(), frames, 0)
    tpl = ds.template(info["template"])
    stored0 = np.load(ds.clip_path(clip))["garment_vertices"][0].astype(np.float64)
    late = slice(frames // 3, None)
    out = []
    for label, cfg in runs:
        t0 = time.perf_counter()
        try:
            res = simulate(tpl, still, body.faces.numpy(), motion.fps, cfg, name=clip,
                           root_translation=np.zeros((frames, 3), np.float32),
                           collision_faces=collision_faces(body, cfg))
        except SimulationFailed as e:
            run = {"label": label, "failed": str(e)}
        else:
            g = res.vertices.astype(np.float64)
            dev = np.sqrt(((g[late] - g[late].mean(0)) ** 2).sum(-1).mean(-1)) * 1000
            step = np.sqrt(((g[1:] - g[:-1]) ** 2).sum(-1).mean(-1))[late] * 1000
            run = {"label": label, "failed": None, "rms_mm": float(dev.mean()), "max_mm": float(dev.max()),
                   "step_mm": float(step.mean()), "start_mm": float(np.sqrt(((g[0] - stored0) ** 2).sum(-1).mean())
                                                                 * 1000), "seconds": time.perf_counter() - t0}
        out.append(run)
        if on_run is not None:
            on_run(run)
    return out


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

    from skinfree.errors import SkinfreeError
    from skinfree.threads import set_threads

    set_threads(a.threads)

    def show(r: dict) -> None:
        if r["failed"]:
            print(f"{r['label']}: failed ({r['failed']})", flush=True)
        else:
            print(f"{r['label']}: {r['seconds']:.0f} s; motion on the still body: {r['rms_mm']:.2f} mm RMS from its "
                  f"mean shape (max {r['max_mm']:.2f}), {r['step_mm']:.2f} mm per frame; frame 0 {r['start_mm']:.2f} "
                  "mm from the stored clip's", flush=True)

    try:
        still_runs(a.data, a.clip, a.frames, a.set, on_run=show)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
