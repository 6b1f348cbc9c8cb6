"""Fusion cost: seconds per frame (batched and one frame at a time), where the time goes, and SDF sign modes.

    .venv/bin/python benchmarks/bench_fusion.py [--garment tshirt] [--frames 8] [--resolution 256]

Inputs are oracle images of skinned + wrinkled garment frames (a walk) on the real anny body, so nothing
needs a trained network or a dataset. One thread (the CPU is shared).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch


def _timeit(fn, repeat: int = 10) -> float:
    fn()
    t = time.perf_counter()
    for _ in range(repeat):
        fn()
    return (time.perf_counter() - t) / repeat


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--garment", default="tshirt")
    ap.add_argument("--frames", type=int, default=8)
    ap.add_argument("--resolution", type=int, default=256)
    a = ap.parse_args()
    torch.set_num_threads(1)

    from skinfree.body import get_body
    from skinfree.eval.metrics import rmse
    from skinfree.fusion import FusionConfig, Fuser
    from skinfree.fusion import losses as L
    from skinfree.fusion.synthetic import add_wrinkles, oracle_images, skin_garment
    from skinfree.garments.builtin import make_builtin
    from skinfree.geometry.sdf import BodySDF
    from skinfree.motion import generate_motion
    from skinfree.render.cameras import front_back_cameras
    from skinfree.geometry.mesh import vertex_normals
    from skinfree.render.raster import rasterize_template

    body = get_body()
    tpl = make_builtin(a.garment, body)
    m = generate_motion("walk", body.bone_names, num_frames=a.frames + 10, seed=0)
    sl = slice(10, 10 + a.frames)
    gt, bv = skin_garment(tpl, body, torch.from_numpy(m.poses[sl]), torch.from_numpy(m.root_translation[sl]))
    gt = add_wrinkles(gt, tpl.faces, amplitude=0.003, wavelength=0.1)
    t = time.perf_counter()
    raster = rasterize_template(tpl.vertices, tpl.faces, front_back_cameras(tpl.vertices, a.resolution))
    t_raster = time.perf_counter() - t
    t = time.perf_counter()
    fuser = Fuser(tpl.vertices, tpl.faces, raster, tpl.garment_type, FusionConfig())
    t_setup = time.perf_counter() - t
    pos, nrm = oracle_images(fuser.renderer, gt, tpl.faces)
    bf = body.faces
    print(f"{a.garment}: {tpl.num_vertices} vertices, {len(tpl.faces)} faces, {a.resolution} px, "
          f"{fuser.renderer.vid.shape[0]} covered pixels (both views), {int((~fuser.plan.visible).sum())} hidden")
    print(f"one-off per template: raster {t_raster:.2f} s, fuser set-up (renderer, lsq factor, plan) {t_setup:.2f} s")

    fuser(pos[:1], nrm[:1], bv[:1], bf)  # warm-up (warp kernel load)
    t = time.perf_counter()
    res = fuser(pos, nrm, bv, bf)
    batched = (time.perf_counter() - t) / a.frames
    t = time.perf_counter()
    for b in range(a.frames):
        fuser(pos[b:b + 1], nrm[b:b + 1], bv[b:b + 1], bf)
    single = (time.perf_counter() - t) / a.frames
    d = res.diagnostics
    print(f"\nseconds per frame: batched ({a.frames} frames) {batched:.3f}, one frame at a time {single:.3f} "
          f"(batched is {single / batched:.2f}x faster)")
    print(f"  of a batched run, per frame: readout {d['init']['seconds'] / a.frames:.4f}, sdf build "
          f"{d.get('sdf_build_seconds', 0) / a.frames:.4f}, edge stage {d['edge_init']['seconds'] / a.frames:.3f}, "
          f"normal stage {d['normal']['seconds'] / a.frames:.3f}")
    print(f"  oracle RMSE (mm): init {rmse(res.stages['init'], gt).mean():.2f}, "
          f"full {rmse(res.vertices, gt).mean():.2f}")

    # one normal-fusion step, term by term, for the whole batch
    x = res.stages["edge_init"].clone().requires_grad_(True)
    target = x.detach().clone()
    sdf = BodySDF(bv, bf)
    tgt = fuser.renderer.pixels(nrm)
    edges, rest = fuser.edges, fuser.rest_lengths
    parts = {
        "vertex normals": lambda: vertex_normals(x, fuser.faces),
        "L_r (incl. normals)": lambda: fuser._normal_render_loss(vertex_normals(x, fuser.faces), tgt),
        "L_rn (incl. normals)": lambda: L.normal_consistency_loss(vertex_normals(x, fuser.faces), edges),
        "L_e": lambda: L.edge_loss(x, edges, rest),
        "L_rv": lambda: L.displacement_loss(x, target),
        "L_c (SDF, exact everywhere)": lambda: L.collision_loss(sdf(x)),
        "L_c (SDF, as fusion runs it)": lambda: L.collision_loss(sdf(x, outside_bound_ok=True)),
    }
    with torch.no_grad():
        fwd = {k: _timeit(f) for k, f in parts.items()}
    opt = torch.optim.Adam([x], lr=1e-3)

    def step():
        opt.zero_grad()
        n = vertex_normals(x, fuser.faces)
        loss = (fuser._normal_render_loss(n, tgt) + 0.001 * L.normal_consistency_loss(n, edges)
                + 100 * L.edge_loss(x, edges, rest) + 0.02 * L.displacement_loss(x, target)
                + 100 * L.collision_loss(sdf(x, outside_bound_ok=True))).sum()
        loss.backward()
        opt.step()

    full = _timeit(step)
    used = [k for k in fwd if k not in ("vertex normals", "L_c (SDF, exact everywhere)")]
    forward = sum(fwd[k] for k in used) - fwd["vertex normals"]  # one normals pass is shared in a step
    print(f"\none normal-fusion step for {a.frames} frames: {1000 * full:.1f} ms "
          f"({1000 * full / a.frames:.2f} ms per frame)")
    for k, v in fwd.items():
        print(f"  forward {k:<28} {1000 * v:7.2f} ms")
    print(f"  backward + Adam (the rest)           {1000 * (full - forward):7.2f} ms")

    # SDF sign modes along a fusion-like random walk (1 mm steps) of garment points near the body
    print("\nSDF to the posed body, 100 queries of all garment vertices of all frames (1 mm random steps):")
    rng = np.random.default_rng(0)
    walk = [gt.numpy()]
    for _ in range(99):
        walk.append((walk[-1] + rng.normal(scale=0.001 / np.sqrt(3), size=walk[-1].shape)).astype(np.float32))
    signs = {}
    for mode in ("winding", "normal", "cached"):
        s = BodySDF(bv, bf, sign_mode=mode)
        t = time.perf_counter()
        out = [np.sign(s.query(p)[0].numpy()) for p in walk]
        dt = (time.perf_counter() - t) / len(walk)
        signs[mode] = np.stack(out)
        extra = ""
        if mode == "cached":
            extra = f", winding number for {s.stats['winding_points'] / s.stats['points']:.1%} of point queries"
        print(f"  {mode:<8} {1000 * dt:7.2f} ms per query{extra}")
    for mode in ("normal", "cached"):
        print(f"  {mode} signs agree with winding on {100 * (signs[mode] == signs['winding']).mean():.3f}% of points")


if __name__ == "__main__":
    main()
