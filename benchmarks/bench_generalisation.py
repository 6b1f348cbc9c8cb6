"""How far the test motions lie from the training ones, measured with the CPU default's position base.

    .venv/bin/python benchmarks/bench_generalisation.py --data data/bench --garment dress
        [--probes where curve drop ceiling arx] [--draws 6] [--threads N]

Every probe fits the base of ``cpu_model_config()`` (anchored kernel ridge with motion history, the one the
position network adds its residual to) in closed form and prints the test split's image error: the 3D distance
between predicted and true garment images, mean over garment pixels and frames, mm, procedural / mocap (``@``
in the clip name) / all.

- ``where``: the error of the base fitted on every training clip, by quarter of the garment's height in the
  images (top to bottom): where a loose garment's error sits.
- ``curve``: fitted on random subsets of n training clips (mean of ``--draws``): does more of the same help?
- ``drop``: without the mocap training clips, and without each procedural kind in turn.
- ``ceiling``: each test clip predicted from the training clips; from them plus the other test clips; and from
  all of them with itself (every 2nd frame of the added clips; its other frames interpolated): how far the
  clip is from every other one, and how well this base represents it when it has seen it.
- ``arx``: a linear dynamical model (ARX) of the garment's principal components driven by the body's, fitted
  with teacher forcing and rolled out over each test clip from the static ridge's first frame, against that
  static ridge on the same components (anchor as the base's; no kernel): a learned temporal model in its
  simplest form.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np
import torch

from _frames import stack_frames

PROBES = ("where", "curve", "drop", "ceiling", "arx")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--probes", nargs="+", choices=PROBES, default=list(PROBES))
    ap.add_argument("--draws", type=int, default=6, help="random clip subsets per size (curve)")
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.model.config import cpu_model_config
    from skinfree.model.linear_base import RidgeBase
    from skinfree.threads import set_threads

    set_threads(a.threads)
    if a.draws < 1:
        print("--draws must be at least 1", file=sys.stderr)
        return 2
    cfg = cpu_model_config()
    lags = tuple(cfg.history_lags())
    g = a.garment
    try:
        tr = stack_frames(a.data, "train", g, 64, history=lags)
        te = stack_frames(a.data, "test", g, 64, history=lags)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    mask, mm = tr["mask"].float(), tr["mm"]
    pix = mask[:, 0] > 0.5
    clips = np.array(sorted(set(tr["clip"])))
    mocap = te["mocap"]

    def take(d: dict, sel: np.ndarray) -> dict:
        idx = torch.from_numpy(np.nonzero(sel)[0])
        return {k: d[k][idx].float() for k in ("body_pos", "target_pos") + (("body_pos_history",) if lags else ())}

    def join(*parts: dict) -> dict:
        return {k: torch.cat([p[k] for p in parts]) for k in parts[0]}

    def pixel_error(fit: dict, held: dict) -> torch.Tensor:
        """(F, P) error mm at the garment pixels of the held frames under the base fitted on the fit frames."""
        r = RidgeBase.from_config(cfg)
        r.fit(g, fit["body_pos"], fit["target_pos"], mask, tr["template_pos"][0].float(), fit.get("body_pos_history"))
        n = len(held["body_pos"])
        pred = torch.cat([r([g] * len(s), held["body_pos"][s], held["body_pos_history"][s] if lags else None)
                          for s in torch.arange(n).split(64)])
        return (pred - held["target_pos"]).norm(dim=2)[:, pix].double() * mm

    def error(fit: dict, held: dict) -> torch.Tensor:
        """(F,) image error mm of the held frames."""
        return pixel_error(fit, held).mean(1)

    def row(e: torch.Tensor, sel: torch.Tensor | None = None) -> str:
        m = mocap if sel is None else mocap[sel]
        parts = [f"{float(e[s].mean()):.2f}" if bool(s.any()) else "-" for s in (~m, m)]
        return f"{parts[0]} / {parts[1]} (all {float(e.mean()):.2f})"

    test = take(te, np.ones(len(te["clip"]), bool))
    train = take(tr, np.ones(len(tr["clip"]), bool))
    print(f"{g}: {len(clips)} training clips ({len(tr['clip'])} frames), {len(te['clip'])} test frames "
          f"({int(mocap.sum())} mocap); base: kernel weight {cfg.base_kernel:g}, width {cfg.base_kernel_width:g}, "
          f"{cfg.base_components} components, history {list(lags)}; test image error mm procedural / mocap")
    per_pixel = pixel_error(train, test)
    full = per_pixel.mean(1)
    print(f"all {len(clips)} training clips: {row(full)}", flush=True)
    rng = np.random.default_rng(0)

    if "where" in a.probes:
        ys = torch.arange(pix.shape[1]).view(1, -1, 1).expand_as(pix)[pix]  # image row of each garment pixel
        edges = np.linspace(int(ys.min()), int(ys.max()) + 1, 5).astype(int)
        print("\nwhere: by quarter of the garment's height in the images, top to bottom: mean mm (share of the error)")
        for name, sel in (("procedural", ~mocap), ("mocap", mocap)):
            if not bool(sel.any()):
                continue
            e = per_pixel[sel]
            parts = [f"{float(e[:, q].mean()):.1f} ({100 * float(e[:, q].sum() / e.sum()):.0f} %)"
                     for q in ((ys >= edges[b]) & (ys < edges[b + 1]) for b in range(4))]
            print(f"  {name}: " + ", ".join(parts), flush=True)

    if "curve" in a.probes:
        print("\ncurve: random subsets of the training clips (mean of draws)")
        for n in sorted({n for n in (len(clips) * f // 4 for f in (1, 2, 3)) if 2 <= n < len(clips)}):
            errs = [error(take(tr, np.isin(tr["clip"], rng.choice(clips, n, replace=False))), test)
                    for _ in range(a.draws)]
            print(f"  {n:2d} clips: {row(torch.stack(errs).mean(0))}", flush=True)
        print(f"  {len(clips):2d} clips: {row(full)}")

    if "drop" in a.probes:
        print("\ndrop: without some training clips")
        mc = np.array(["@" in c for c in tr["clip"]])
        if mc.any() and not mc.all():
            print(f"  without the {len(set(tr['clip'][mc]))} mocap clips: {row(error(take(tr, ~mc), test))}")
        kinds = sorted({c.split("__")[-1].split("_")[0] for c in tr["clip"][~mc]})
        for k in kinds:
            keep = np.array([("@" in c) or c.split("__")[-1].split("_")[0] != k for c in tr["clip"]])
            if not keep.any():
                continue
            print(f"  without {k}: {row(error(take(tr, keep), test))}", flush=True)

    if "ceiling" in a.probes:
        print("\nceiling: each test clip from training / + the other test clips / + all test clips, itself too")
        second = np.arange(len(te["clip"])) % 2 == 0
        for c in sorted(set(te["clip"])):
            held = te["clip"] == c
            hsel = torch.from_numpy(held)
            fits = [train, join(train, take(te, second & ~held)), join(train, take(te, second))]
            e = [float(error(f, take(te, held)).mean()) for f in fits]
            print(f"  {c}{' (mocap)' if bool(mocap[hsel][0]) else ''}: {e[0]:.2f} / {e[1]:.2f} / {e[2]:.2f}",
                  flush=True)

    if "arx" in a.probes:
        arx(tr, te, mask, mm, pix, mocap, g, row)
    return 0


def arx(tr: dict, te: dict, mask: torch.Tensor, mm: float, pix: torch.Tensor, mocap: torch.Tensor, g: str,
        row) -> None:
    """The ARX probe (see the module docstring); prints one line per model."""
    from skinfree.model.linear_base import RidgeBase

    anchor = RidgeBase(1, 1e12, anchor=True)  # damping this large: the anchor alone, plus its mean offset
    anchor.fit(g, tr["body_pos"].float(), tr["target_pos"].float(), mask, tr["template_pos"][0].float())
    b_tr = anchor([g] * len(tr["body_pos"]), tr["body_pos"].float()).double()
    b_te = anchor([g] * len(te["body_pos"]), te["body_pos"].float()).double()
    yi = torch.nonzero((mask > 0.5).expand_as(tr["target_pos"][0]).reshape(-1)).squeeze(1)
    xi = torch.nonzero(tr["body_pos"].reshape(len(b_tr), -1).abs().amax(0) > 0).squeeze(1)
    x, xh = tr["body_pos"].reshape(len(b_tr), -1)[:, xi], te["body_pos"].reshape(len(b_te), -1)[:, xi]
    y = (tr["target_pos"] - b_tr).reshape(len(b_tr), -1)[:, yi]
    mx, my = x.mean(0), y.mean(0)
    k = 32
    vx = torch.linalg.svd(x - mx, full_matrices=False)[2][:k]
    vy = torch.linalg.svd(y - my, full_matrices=False)[2][:k]
    z, zh, gc = (x - mx) @ vx.T, (xh - mx) @ vx.T, (y - my) @ vy.T
    one = torch.ones(len(z), 1, dtype=z.dtype)

    def ridge(f: torch.Tensor, t: torch.Tensor, lam: float) -> torch.Tensor:
        s = float((f * f).sum(0).mean())
        return torch.linalg.solve(f.T @ f + lam * s * torch.eye(f.shape[1], dtype=f.dtype), f.T @ t)

    def earlier(v: torch.Tensor, clip: np.ndarray, lag: int) -> torch.Tensor:
        out = v.clone()
        for c in set(clip):
            idx = np.nonzero(clip == c)[0]
            out[idx] = v[idx[np.maximum(np.arange(len(idx)) - lag, 0)]]
        return out

    def error(coef: torch.Tensor) -> torch.Tensor:
        pred = b_te.clone().reshape(len(b_te), -1)
        pred[:, yi] += coef @ vy + my
        return (pred.reshape(b_te.shape) - te["target_pos"]).norm(dim=2)[:, pix].mean(1) * mm

    print(f"\narx: {k} body and {k} garment components over the pixel anchor (procedural / mocap)")
    static = {}
    for lam in (0.1, 1.0, 3.0):
        static[lam] = ridge(torch.cat([z, one], 1), gc, lam)
        pred = torch.cat([zh, one[:1].expand(len(zh), 1)], 1) @ static[lam]
        print(f"  static linear ridge, damping {lam:g}: {row(error(pred))}")
    first = torch.cat([zh, one[:1].expand(len(zh), 1)], 1) @ static[1.0]
    for p, dlags, lam in ((1, (1, 3, 9), 1.0), (2, (), 1.0), (2, (1, 3, 9), 0.3), (2, (1, 3, 9), 1.0),
                          (2, (1, 3, 9), 3.0), (4, (1, 3, 9), 1.0)):
        feats = ([z] + [z - earlier(z, tr["clip"], d) for d in dlags]
                 + [earlier(gc, tr["clip"], i) for i in range(1, p + 1)])
        w = ridge(torch.cat(feats + [one], 1), gc, lam)
        out = torch.zeros(len(zh), k, dtype=z.dtype)
        for c in set(te["clip"]):
            idx = np.nonzero(te["clip"] == c)[0]
            past = [first[idx[0]]] * p  # before the clip: the static ridge's first frame
            for t, i in enumerate(idx):
                f = [zh[i]] + [zh[i] - zh[idx[max(t - d, 0)]] for d in dlags] + [past[-j] for j in range(1, p + 1)]
                out[i] = torch.cat(f + [one[0]]) @ w
                past.append(out[i])
        a_ar = w[k * (1 + len(dlags)):k * (1 + len(dlags) + p)].T  # (k, p k): the autoregressive part
        comp = torch.zeros(p * k, p * k, dtype=z.dtype)
        comp[:k] = a_ar
        comp[k:, :-k] = torch.eye((p - 1) * k, dtype=z.dtype)
        rho = float(torch.linalg.eigvals(comp).abs().max())
        print(f"  ARX, {p} past garment frame(s), body changes over {list(dlags)}, damping {lam:g} "
              f"(spectral radius {rho:.2f}): {row(error(out))}", flush=True)


if __name__ == "__main__":
    sys.exit(main())
