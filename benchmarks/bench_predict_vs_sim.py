"""Predicting against simulating: one clip, one run, one machine.

    .venv/bin/python benchmarks/bench_predict_vs_sim.py --data runs/demo/data --garment tshirt [--frames 30]
        [--run runs/demo/run] [--fusion fast] [--motion 131_01_walk@4.5-6.5] [--threads N] [--batch 16]
        [--sweep 1 4] [--precision bf16]

Simulates the clip with newton (the dataset's simulation settings, after a kernel warm-up) and predicts
it (body, render, networks, fusion, timed apart). With ``--run`` the run's trained networks are used;
without, networks of ``--config`` with random weights (the same cost: timing does not depend on the
weights) and the dataset's templates. ``--sweep`` also times prediction at other batch sizes (frames per
network and fusion call), in the same run, against ``--batch``. The networks' FLOP floor is their FLOPs at the
machine's 1024^2 matmul rate, sampled before and after each timed batch (the median; the range is printed, and
on a shared host it can span a factor of two). The last line is ``ratio: X.X`` (simulate / predict seconds per
frame, at ``--batch``).
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import torch


def _predictor(a, ds):
    """(GarmentPredictor-like object with .cache/.net/._fuser, label)."""
    from skinfree.fusion.fuse import FusionConfig
    from skinfree.fusion.predict import GarmentPredictor

    fusion = FusionConfig.preset(a.fusion)
    if a.run:
        return GarmentPredictor(a.run, a.data, fusion, precision=a.precision), f"trained run {a.run}"
    from skinfree.model.network import TransferNet
    from skinfree.model.predictor import TransferPredictor
    from skinfree.render.encoding import PositionEncoding
    from skinfree.render.image_dataset import RenderCache
    from skinfree.train.config import make_train_config

    cfg = make_train_config(a.config, [])
    size = a.image_size or cfg.render.image_size
    cfg.render.image_size = size
    cache = RenderCache(ds, size)
    if not ds.clip_ids(split="train"):  # templates only: any encoding costs the same
        v = np.concatenate([cache.template_vertices(g) for g in ds.template_names])
        pad = 0.5 * (v.max(0) - v.min(0)).max()
        cache._encoding = PositionEncoding(v.min(0) - pad, v.max(0) + pad)
    gp = GarmentPredictor.__new__(GarmentPredictor)
    gp.run, gp.cache, gp.fusion, gp._fusers = None, cache, fusion, {}
    nets = {m: TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False) for m in ("pos", "nrm")}
    for modality, net in nets.items():
        if net.ridge is not None:
            # untrained: a ridge base fitted to noise over every pixel costs at least what a real one does
            # (a real base reads only the body's pixels)
            net.ridge.for_modality(modality)
            g = torch.Generator().manual_seed(0)
            for name in ds.template_names:
                shape = (max(4, cfg.model.base_components + 1), 2, 3, size, size)
                hist = (torch.rand(shape[0], len(net.ridge.history), *shape[1:], generator=g)
                        if net.ridge.uses_history() else None)
                net.ridge.fit(name, torch.rand(shape, generator=g), torch.rand(shape, generator=g),
                              torch.ones(2, 1, size, size), torch.rand(shape[1:], generator=g), hist,
                              body_weight=torch.ones(2, 1, size, size))
    gp.net = TransferPredictor(nets, cfg, precision=a.precision)
    gp.templates = ds.template_names
    base = f", ridge base ({cfg.model.base_components} components, fitted to noise)" if cfg.model.base == "ridge" else ""
    return gp, f"untrained {a.config} networks at {size} px{base}"


def _history(gp, garment: str, img: dict) -> dict | None:
    """The earlier frames' body images a base with ``model.base_history`` takes, within the batch ``img``."""
    lags = gp.lags(garment)
    if not lags:
        return None
    from skinfree.model.linear_base import earlier_frames

    return {"pos": earlier_frames(img["body_pos"], torch.arange(img["body_pos"].shape[0]), lags)}


def matmul_rate(precision: str = "fp32", reps: int = 8) -> float:
    """GFLOP/s of a 1024^2 matmul at ``precision`` on this process's threads, over ``reps`` products (one warm-up)."""
    x = torch.randn(1024, 1024, dtype=torch.bfloat16 if precision == "bf16" else torch.float32)
    x @ x
    t = time.perf_counter()
    for _ in range(reps):
        x @ x
    return reps * 2 * 1024 ** 3 / (time.perf_counter() - t) / 1e9


def _network_flops(gp, garment, tmpl_img, body, poses, trans, shape, batch) -> float:
    """GFLOP per frame of both networks (the template encoding included, as prediction pays it once)."""
    from _flops import flop_counter

    out = body.forward(poses[:batch], trans[:batch], shape)
    img = gp.cache.render_body_images(out.vertices, out.root_transform, garment, shape)
    gp.net.clear_cache()  # count the template encoding too, as prediction pays it once per garment
    with flop_counter() as fc:
        gp.net.predict(garment, {"pos": tmpl_img["template_pos"], "nrm": tmpl_img["template_nrm"]},
                       {"pos": img["body_pos"], "nrm": img["body_nrm"]}, _history(gp, garment, img))
    return fc.get_total_flops() / 1e9 / batch


def main() -> int:
    from skinfree.model.predictor import TransferPredictor

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True, help="dataset folder holding the garment template")
    ap.add_argument("--garment", required=True)
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--motion", default="131_01_walk@4-5.967", help="motion spec (as for data generate)")
    ap.add_argument("--run", help="trained run (default: untrained networks of --config)")
    ap.add_argument("--config", default="cpu", help="training config whose networks are timed without --run")
    ap.add_argument("--image-size", type=int, help="image size without --run (default: the config's)")
    ap.add_argument("--fusion", default="fast", help="fusion preset (fast, full, ...)")
    ap.add_argument("--batch", type=int, default=16, help="frames per network/fusion batch")
    ap.add_argument("--precision", choices=TransferPredictor.PRECISIONS, default="fp32",
                    help="the networks' precision (bf16: autocast, the ridge base in fp32)")
    ap.add_argument("--sweep", type=int, nargs="*", default=[], metavar="B",
                    help="also time prediction at these batch sizes (batching measured against --batch)")
    ap.add_argument("--threads", type=int, help="torch threads (default: the cores not already busy)")
    a = ap.parse_args()

    from skinfree.data.dataset import GarmentDataset
    from skinfree.data.generate import clip_motion, collision_faces, motion_record
    from skinfree.errors import SkinfreeError
    from skinfree.geometry.frames import to_body_frame
    from skinfree.sim.cloth import SimConfig, simulate
    from skinfree.threads import set_threads

    try:
        threads = set_threads(a.threads)
        ds = GarmentDataset(a.data)
        if a.garment not in ds.template_names:
            raise SkinfreeError(f"{a.data} has no garment {a.garment!r} (has {', '.join(ds.template_names)})")
        tpl = ds.template(a.garment)
        body = ds.body()
        # as data generation makes a clip: ramped in from the rest pose, so the cloth does not start mid-stride
        motion = clip_motion({**motion_record(a.motion), "num_frames": a.frames, "fps": 30.0, "ramp_s": 0.5}, body)
        poses = torch.from_numpy(motion.poses[: a.frames])
        trans = torch.from_numpy(motion.root_translation[: a.frames])
        gp, label = _predictor(a, ds)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    shape = tpl.body_shape
    from _flops import cpu_label

    print(f"cpu: {cpu_label()}")
    print(f"{a.garment}: {tpl.num_vertices} vertices, {a.frames} frames of {a.motion}, {threads} torch thread(s), "
          f"{label}, fusion {a.fusion!r}")

    # simulation as data generation runs it (the dataset's settings, settle frames included in the
    # per-frame cost); the warm-up compiles or loads the kernels
    bo = body.forward(poses, trans, shape)
    bv, bf = bo.vertices.numpy(), body.faces.numpy()
    own = ds.sim_settings(a.garment)
    cfg = SimConfig(**own)
    simulate(tpl, bv[:2], bf, motion.fps, SimConfig(**{**own, "settle_frames": 0}))
    t0 = time.perf_counter()
    try:
        simulate(tpl, bv, bf, motion.fps, cfg, root_translation=motion.root_translation[: a.frames],
                 collision_faces=collision_faces(body, cfg))
    except SkinfreeError as e:
        print(f"error: the simulation failed, no ratio: {e}", file=sys.stderr)
        return 2
    sim = (time.perf_counter() - t0) / (a.frames + cfg.settle_frames)

    # prediction, by part (a warm-up batch first: template tokens, rasters, SDF build, solver factorisation)
    fuser = gp._fuser(a.garment)
    names = ("body", "render", "networks", "fusion")
    parts = dict.fromkeys(names, 0.0)
    tmpl_img = gp.cache.template_images(a.garment)
    enc = gp.cache.encoding()
    from skinfree.render.encoding import decode_normals

    back_max = max(gp.lags(a.garment), default=0)

    def run_batch(sl, timed: bool) -> None:
        # as GarmentPredictor.predict: a base that looks back also renders the frames before the batch
        back = min(sl.start, back_max)
        win = slice(sl.start - back, sl.stop)
        t = time.perf_counter()
        out = body.forward(poses[win], trans[win], shape)
        t1 = time.perf_counter()
        img = gp.cache.render_body_images(out.vertices, out.root_transform, a.garment, shape)
        t2 = time.perf_counter()
        hist = _history(gp, a.garment, img)
        hist = None if hist is None else {"pos": hist["pos"][back:]}
        net = gp.net.predict(a.garment, {"pos": tmpl_img["template_pos"], "nrm": tmpl_img["template_nrm"]},
                             {"pos": img["body_pos"][back:], "nrm": img["body_nrm"][back:]}, hist)
        pos, nrm = enc.decode(net["pos"], dim=2), decode_normals(net["nrm"], normalize=True, dim=2)
        t3 = time.perf_counter()
        fuser(pos, nrm, to_body_frame(out.vertices[back:], out.root_transform[back:]), body.faces)
        t4 = time.perf_counter()
        if timed:
            for k, dt in zip(parts, (t1 - t, t2 - t1, t3 - t2, t4 - t3)):
                parts[k] += dt
            # the floor's rate beside each batch: on a shared host one sample at the end can miss the state
            # the networks ran in by a factor of two
            rates.append(matmul_rate(a.precision))

    def per_frame(batch: int) -> dict[str, float]:
        parts.update(dict.fromkeys(names, 0.0))
        run_batch(slice(0, min(batch, a.frames)), timed=False)
        rates.append(matmul_rate(a.precision))
        for s in range(0, a.frames, batch):
            run_batch(slice(s, min(a.frames, s + batch)), timed=True)
        return {k: v / a.frames for k, v in parts.items()}

    if any(b < 1 for b in [a.batch, *a.sweep]):
        print("error: batch sizes must be >= 1", file=sys.stderr)
        return 2
    rates: list[float] = []
    per = per_frame(a.batch)
    first_rates = list(rates)
    for b in a.sweep:  # same clip, same process; --batch again after, so drift shows
        pb = per_frame(b)
        print(f"batch {b:3d}: " + ", ".join(f"{k} {1000 * v:.1f}" for k, v in pb.items()) + " ms/frame; "
              f"networks {pb['networks'] / per['networks']:.2f}x, fusion {pb['fusion'] / per['fusion']:.2f}x, "
              f"predict {sum(pb.values()) / sum(per.values()):.2f}x the time at batch {a.batch}")
    if a.sweep:
        again = per_frame(a.batch)
        print(f"batch {a.batch:3d}: " + ", ".join(f"{k} {1000 * v:.1f}" for k, v in again.items()) + " ms/frame "
              f"(again; first {1000 * sum(per.values()):.1f} ms/frame in all)")
    gflop = _network_flops(gp, a.garment, tmpl_img, body, poses, trans, shape, min(a.batch, a.frames))
    pred = sum(per.values())
    print(f"simulate: {sim:.3f} s/frame")
    print("predict:  {:.3f} s/frame (".format(pred) + ", ".join(f"{k} {v:.4f}" for k, v in per.items()) + ")")
    peak = float(np.median(first_rates))
    print(f"networks: {gflop:.2f} GFLOP/frame; floor {1000 * gflop / peak:.1f} ms/frame at this machine's "
          f"{peak:.0f} GFLOP/s ({a.precision} matmul, same threads; median of {len(first_rates)} samples taken "
          f"between the timed batches, {min(first_rates):.0f}-{max(first_rates):.0f}); measured "
          f"{1000 * per['networks']:.1f} ms/frame = {per['networks'] * peak / gflop:.2f}x the floor")
    print(f"ratio: {sim / pred:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
