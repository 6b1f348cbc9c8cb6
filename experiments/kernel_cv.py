"""Choosing the kernel ridge base's settings on training clips only: leave-one-clip-out validation.

    .venv/bin/python experiments/kernel_cv.py --data data/bench --garment dress [--every 2]
        [--weights 10 30 100 300] [--widths 0.25 0.5 1 2] [--components 32 64] [--whiten] [--threads N]
        [--history 3 9] [--anchor-gains 0 0.25 0.5 0.75 1]

Over the anchored kernel ridge of ``model.base_kernel`` (weight), ``model.base_kernel_width`` and
``model.base_components``, each training clip is held out in turn and predicted from the others (every
``--every``-th frame); the mean image error in mm over the folds is the validation figure. ``--whiten`` adds
Gaussians on standardised components. For each setting the held-out test split's error (procedural / mocap,
``@`` in the clip name) is printed beside it, so one sees whether validation picks what the test would have.
``--history L..`` adds a probe of the lags ``model.base_history`` takes: the Gaussian part also sees the body
components' differences to L frames before (beside the current frame), validated the same way; run it once per
set of lags to compare them. ``--anchor-gains W..`` validates ``model.base_anchor_gain`` (how far each garment
pixel follows its body pixel by a fitted factor) the same way, at the default's components, width and weight
(and with ``--history`` if given).
Rows are sorted by validation error; the last line names the validation pick and the default's row.
"""

from __future__ import annotations

import argparse
import itertools
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))

from _frames import stack_frames  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--every", type=int, default=2, help="use every k-th frame")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--weights", type=float, nargs="+", default=[10.0, 30.0, 100.0, 300.0])
    ap.add_argument("--widths", type=float, nargs="+", default=[0.25, 0.5, 1.0, 2.0])
    ap.add_argument("--components", type=int, nargs="+", default=[32, 64])
    ap.add_argument("--whiten", action="store_true")
    ap.add_argument("--history", type=int, nargs="*", default=[])
    ap.add_argument("--anchor-gains", type=float, nargs="*", default=[])
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.model.config import cpu_model_config
    from skinfree.model.linear_base import RidgeBase
    from skinfree.threads import set_threads

    set_threads(a.threads)
    g = a.garment
    if a.every < 1 or min(a.weights + a.widths) <= 0 or min(a.components) < 1:
        print("--every, --weights, --widths and --components must be positive", file=sys.stderr)
        return 2
    if any(not 0 <= w <= 1 for w in a.anchor_gains):
        print("--anchor-gains must be in [0, 1]", file=sys.stderr)
        return 2

    def stack(split: str) -> dict:
        d = stack_frames(a.data, split, g, a.image_size)
        at = {(c, f): i for i, (c, f) in enumerate(zip(d["clip"], d["frame"]))}
        first = {c: d["frame"][d["clip"] == c].min() for c in set(d["clip"])}
        d["lag"] = {L: torch.tensor([at[(c, max(f - L, first[c]))] for c, f in zip(d["clip"], d["frame"])])
                    for L in a.history}
        return d

    try:
        tr, te = stack("train"), stack("test")
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    mask5, mm = tr["mask"], tr["mm"]
    pix = mask5[:, 0] > 0.5
    yi = torch.nonzero((mask5 > 0.5).expand_as(tr["target_pos"][0]).reshape(-1)).squeeze(1)
    default = cpu_model_config()

    def rows(d: dict, sel: np.ndarray) -> dict:
        idx = torch.from_numpy(np.nonzero(sel)[0])
        return {"body": d["body_pos"][idx], "target": d["target_pos"][idx], "template": d["template_pos"][0],
                "full": d, "idx": idx}

    def evaluate(fit: dict, held: dict, history: tuple[int, ...] = (), gain: float = 0.0,
                 only: tuple | None = None) -> dict:
        """{(k, white, width, weight): (F,) per-frame image error mm} of held-out frames, over the grid or
        at the one setting ``only``."""
        # damping this large: the anchor alone, plus its mean offset
        anchor = RidgeBase(1, 1e12, anchor=True, anchor_gain=gain)
        anchor.fit(g, fit["body"].float(), fit["target"].float(), mask5.float(), fit["template"].float())
        base_fit = anchor([g] * len(fit["body"]), fit["body"].float()).double()
        base_held = anchor([g] * len(held["body"]), held["body"].float()).double()
        y = (fit["target"] - base_fit).reshape(len(base_fit), -1)[:, yi]
        my = y.mean(0)
        xi = torch.nonzero(fit["body"].reshape(len(base_fit), -1).abs().amax(0) > 0).squeeze(1)

        def flat(d: dict, idx: torch.Tensor) -> torch.Tensor:
            return d["body_pos"][idx].reshape(len(idx), -1)[:, xi]

        xf = flat(fit["full"], fit["idx"])
        mx = xf.mean(0)
        _, _, vt = torch.linalg.svd(xf - mx, full_matrices=False)
        out = {}
        for k in [only[0]] if only else a.components:
            basis = vt[:k].T

            def comps(d: dict, idx: torch.Tensor) -> torch.Tensor:
                z = (flat(d, idx) - mx) @ basis
                lags = [z - (flat(d, d["lag"][L][idx]) - mx) @ basis for L in history]
                return torch.cat([z, *lags], 1) if lags else z

            zf, zh = comps(fit["full"], fit["idx"]), comps(held["full"], held["idx"])
            lf, lh = zf[:, :k], zh[:, :k]  # the linear part sees the current frame only
            damping = float((lf * lf).sum(0).mean())
            lin, lin_h = lf @ lf.T, lh @ lf.T
            for white in (only[1],) if only else ((False, True) if a.whiten else (False,)):
                sd = zf.std(0) if white else torch.ones(zf.shape[1], dtype=zf.dtype)
                d2, d2h = torch.cdist(zf / sd, zf / sd).square(), torch.cdist(zh / sd, zf / sd).square()
                med = float(d2[d2 > 0].median())
                for width, weight in [only[2:]] if only else itertools.product(a.widths, a.weights):
                    c = weight * float(lin.diagonal().mean())
                    kern = lin + c * torch.exp(-d2 / (width * med))
                    alpha = torch.linalg.solve(kern + damping * torch.eye(len(kern), dtype=kern.dtype), y - my)
                    pred = base_held.clone().reshape(len(base_held), -1)
                    pred[:, yi] += (lin_h + c * torch.exp(-d2h / (width * med))) @ alpha + my
                    err = (pred.reshape(base_held.shape) - held["target"]).norm(dim=2)[:, pix] * mm
                    out[(k, white, width, weight)] = err.mean(1)
        return out

    every = np.arange(len(tr["clip"])) % a.every == 0
    clips = sorted(set(tr["clip"]))
    if len(clips) < 2:
        print("error: leave-one-clip-out needs at least 2 training clips", file=sys.stderr)
        return 2
    folds: dict = {}
    hfolds: dict = {}
    for i, c in enumerate(clips):
        held = tr["clip"] == c
        for key, e in evaluate(rows(tr, every & ~held), rows(tr, every & held)).items():
            folds.setdefault(key, []).append(float(e.mean()))
        if a.history:
            for key, e in evaluate(rows(tr, every & ~held), rows(tr, every & held), tuple(a.history)).items():
                hfolds.setdefault(key, []).append(float(e.mean()))
        print(f"fold {i + 1}/{len(clips)}: {c}", file=sys.stderr, flush=True)
    mocap = torch.from_numpy(np.array(["@" in c for c in te["clip"]]))
    alltest = np.ones(len(te["clip"]), bool)
    test = evaluate(rows(tr, every), rows(te, alltest))

    def split_err(e: torch.Tensor) -> str:
        parts = [f"{float(e[s].mean()):.2f}" if bool(s.any()) else "-" for s in (~mocap, mocap)]
        return f"{parts[0]} / {parts[1]} (all {float(e.mean()):.2f})"

    print(f"{g}: {len(clips)} training clips, {int(every.sum())} training frames, {len(te['clip'])} test frames "
          f"({int(mocap.sum())} mocap), {a.image_size} px; mean image error mm")
    print("| components | whitened | width | weight | validation (leave one clip out) | test procedural / mocap |")
    print("|---|---|---|---|---|---|")
    order = sorted(folds, key=lambda key: np.mean(folds[key]))
    for key in order:
        k, white, width, weight = key
        print(f"| {k} | {'yes' if white else 'no'} | {width:g} | {weight:g} | {np.mean(folds[key]):.2f} | "
              f"{split_err(test[key])} |")
    if a.history:
        hist = evaluate(rows(tr, every), rows(te, alltest), tuple(a.history))
        print(f"\nprobe: the Gaussian part also sees the differences to {a.history} frames before; validation "
              f"with / without, then test with / without")
        for key in sorted(hist, key=lambda key: np.mean(hfolds[key])):
            k, white, width, weight = key
            print(f"  k={k} whitened={'yes' if white else 'no'} width={width:g} weight={weight:g}: validation "
                  f"{np.mean(hfolds[key]):.2f} / {np.mean(folds[key]):.2f}; test {split_err(hist[key])} / "
                  f"{split_err(test[key])}")
    dkey = (default.base_components, False, default.base_kernel_width, default.base_kernel)
    if a.anchor_gains:
        print(f"\nprobe: the anchor gain (model.base_anchor_gain), k={dkey[0]} width={dkey[2]:g} weight={dkey[3]:g}"
              f"{f', history {a.history}' if a.history else ''}: validation (leave one clip out); test")
        for w in a.anchor_gains:
            val = [float(evaluate(rows(tr, every & ~held), rows(tr, every & held), tuple(a.history), w,
                                  dkey)[dkey].mean()) for held in (tr["clip"] == c for c in clips)]
            e = evaluate(rows(tr, every), rows(te, alltest), tuple(a.history), w, dkey)[dkey]
            print(f"  gain {w:g}: validation {np.mean(val):.2f}; test {split_err(e)}", flush=True)
    pick = order[0]
    dtxt = f"{split_err(test[dkey])}, validation {np.mean(folds[dkey]):.2f}" if dkey in test else "not in the grid"
    print(f"validation picks k={pick[0]} whitened={'yes' if pick[1] else 'no'} width={pick[2]:g} weight={pick[3]:g}: "
          f"test {split_err(test[pick])}; the default (k={dkey[0]}, width {dkey[2]:g}, weight {dkey[3]:g}): {dtxt}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
