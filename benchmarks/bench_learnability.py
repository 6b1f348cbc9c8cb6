"""Why does the position network not learn past its ridge base, and what makes it learn?

    .venv/bin/python benchmarks/bench_learnability.py --data DATASET --garment G [--steps 250]
        [--variants plain scale scale+crossfit scale+crossfit+skip] [--overfit 150]
        [--overfit-variants plain scale scale+skip] [--threads 1]

Everything is measured on the training and validation splits (the test clips are not read). It prints:

1. **The base alone**: its image error (3D distance per garment pixel, mm) on the training frames it was fitted
   on, on each training clip predicted by a base fitted without that clip (leave-one-clip-out), and on the
   validation frames. A base that fits its own frames far better than new ones leaves the network a training
   residual unlike the one it meets on new motion.
2. **One clip overfitted** (``--overfit N`` steps on the frames of one training clip, over the leave-one-clip-out
   base of that clip): can the network fit a residual it sees again and again? ``plain`` is the CPU config without the
   pieces named below (the CPU default has them all: ``scale+crossfit+skip``). It also prints what one fixed image
   (the clip's mean residual) added to the base reaches: a network that does no better has learnt only that.
3. **Each variant trained** ``--steps`` steps on all training frames from the same initial weights and batches:
   training loss and validation image error every 50 steps, and the gradient norm per block (encoder,
   cross-attention, decoder, pixel path, output layer) at steps 0, 50 and the last.

Variants combine, with ``+``: ``scale`` (``model.residual_scale=auto``: the decoder's output times the training
residual's RMS), ``crossfit`` (``model.base_crossfit=5``: trained over out-of-fold bases), ``skip``
(``model.decoder.skip_channels=32``: a full-resolution path from the template, body and base images and the body's
and base's offsets from the template in units of their training RMS), ``l2``
(a squared loss instead of the L1), ``lr1e3`` (learning rate 1e-3).
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

import numpy as np
import torch

from _frames import stack_frames

KNOWN = ("plain", "scale", "crossfit", "skip", "l2", "lr1e3")


def block_grad_norms(net) -> dict[str, float]:
    """Gradient norm of each block of a TransferNet (after ``backward``)."""
    groups = {"encoder": net.encoder, "refine": net.refine, "decoder": net.decoder.body,
              "out": net.decoder.out}
    if net.decoder.skip is not None:
        groups["pixel path"] = torch.nn.ModuleList([net.decoder.skip, net.decoder.fuse])
    out = {}
    for name, mod in groups.items():
        sq = sum(float(p.grad.pow(2).sum()) for p in mod.parameters() if p.grad is not None)
        out[name] = sq ** 0.5
    return out


def configure(variant: str, folds: int):
    """The CPU training config with the variant's pieces."""
    from skinfree.train.config import make_train_config

    parts = set(variant.split("+"))
    bad = parts - set(KNOWN)
    if bad:
        raise SystemExit(f"error: unknown variant part {sorted(bad)[0]!r} (known: {', '.join(KNOWN)})")
    cfg = make_train_config("cpu")
    cfg.model.residual_scale = "auto" if "scale" in parts else 1.0
    cfg.model.base_crossfit = folds if "crossfit" in parts else 0
    cfg.model.decoder.skip_channels = 32 if "skip" in parts else 0
    if "lr1e3" in parts:
        cfg.optim.lr = 1e-3
    return cfg, parts


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--steps", type=int, default=250)
    ap.add_argument("--overfit", type=int, default=150, help="steps on one training clip (0: skip)")
    ap.add_argument("--overfit-variants", nargs="+", default=["plain", "scale", "scale+skip"])
    ap.add_argument("--variants", nargs="+", default=["plain", "scale", "scale+crossfit", "scale+crossfit+skip"])
    ap.add_argument("--folds", type=int, default=5)
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.model import TransferNet, masked_l1
    from skinfree.model.network import fold_views, unfold_views
    from skinfree.threads import set_threads
    from skinfree.train.trainer import crossfit_folds, lr_at

    set_threads(a.threads)
    cfg0, _ = configure("plain", a.folds)
    lags = tuple(cfg0.model.history_lags())
    g = a.garment
    try:
        tr = stack_frames(a.data, "train", g, cfg0.render.image_size, history=lags)
        va = stack_frames(a.data, "val", g, cfg0.render.image_size, history=lags)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for d in (tr, va):
        for k in ("template_pos", "body_pos", "target_pos", "body_pos_history"):
            if k in d:
                d[k] = d[k].float()
    mask, mm = tr["mask"].float(), tr["mm"]
    pix = mask[:, 0] > 0.5
    hist = "body_pos_history" if lags else None
    views = tr["body_pos"].shape[1]

    def run_base(r, d: dict, idx: np.ndarray) -> torch.Tensor:
        s = torch.from_numpy(np.asarray(idx))
        return torch.cat([r([g] * len(b), d["body_pos"][b], d[hist][b] if hist else None) for b in s.split(64)])

    def fit(r, sel: np.ndarray) -> None:
        s = torch.from_numpy(np.nonzero(sel)[0])
        r.fit(g, tr["body_pos"][s], tr["target_pos"][s], mask, tr["template_pos"][0], tr[hist][s] if hist else None,
              tr["loose"], body_weight=tr["body_weight"])

    def err_mm(pred: torch.Tensor, d: dict) -> float:
        return float((pred - d["target_pos"]).norm(dim=2)[:, pix].mean()) * mm

    torch.manual_seed(0)
    net0 = TransferNet(cfg0.model, cfg0.render.image_size, load_pretrained=False)
    net0.ridge.for_modality("pos")
    unfitted = copy.deepcopy(net0.ridge)
    fit(net0.ridge, np.ones(len(tr["clip"]), bool))
    clips = np.array(tr["clip"])
    with torch.no_grad():
        base_tr = run_base(net0.ridge, tr, np.arange(len(clips)))
        base_va = run_base(net0.ridge, va, np.arange(len(va["clip"])))
        loo = torch.zeros_like(tr["target_pos"])
        for c in sorted(set(clips)):
            r = copy.deepcopy(unfitted)
            fit(r, clips != c)
            loo[torch.from_numpy(np.nonzero(clips == c)[0])] = run_base(r, tr, np.nonzero(clips == c)[0])
        folds = crossfit_folds(list(clips), a.folds)
        oof = torch.zeros_like(tr["target_pos"])
        for f in range(a.folds):
            held = folds == f
            r = copy.deepcopy(unfitted)
            fit(r, ~held)
            oof[torch.from_numpy(np.nonzero(held)[0])] = run_base(r, tr, np.nonzero(held)[0])
    print(f"{g}: {len(clips)} training frames in {len(set(clips))} clips, {len(va['clip'])} validation frames; "
          f"image error mm (3D distance per garment pixel)")
    print(f"base alone: training frames {err_mm(base_tr, tr):.2f} (fitted on them), leave-one-clip-out "
          f"{err_mm(loo, tr):.2f}, {a.folds}-fold out-of-fold {err_mm(oof, tr):.2f}, validation "
          f"{err_mm(base_va, va):.2f}", flush=True)
    trmask = mask.unsqueeze(0).expand(len(clips), *mask.shape)

    def forward(net, d, idx, base):
        p = net(fold_views(d["template_pos"][idx]), fold_views(d["body_pos"][idx]), None, None,
                fold_views(base[idx]))
        return unfold_views(p, views)

    @torch.no_grad()
    def predict(net, d, base) -> torch.Tensor:
        net.eval()
        out = torch.cat([forward(net, d, s, base) for s in torch.arange(len(d["clip"])).split(32)])
        net.train()
        return out

    def train(variant: str, idx_pool: np.ndarray, base_pool: torch.Tensor, steps: int, report):
        cfg, parts = configure(variant, a.folds)
        cfg.iterations = steps
        torch.manual_seed(0)
        net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False)
        net.ridge = None
        src = net0.state_dict()
        net.load_state_dict({k: v for k, v in src.items() if not k.startswith("ridge.")}, strict=False)
        base = oof if "crossfit" in parts else base_pool
        if cfg.model.residual_scale == "auto":
            res = (tr["target_pos"][idx_pool] - base[idx_pool]) * trmask[idx_pool]
            net.residual_scale.fill_(float(res.pow(2).sum() / (3 * trmask[idx_pool].sum())) ** 0.5)
        if net.decoder.skip is not None:
            m3 = trmask[idx_pool].expand(-1, -1, 3, -1, -1) > 0.5
            t = tr["template_pos"][idx_pool]
            net.offset_scale.copy_(torch.tensor([float((x - t)[m3].pow(2).mean().sqrt())
                                                 for x in (tr["body_pos"][idx_pool], base[idx_pool])]))
        params = [p for p in net.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=cfg.optim.lr, betas=tuple(cfg.optim.betas))
        gen = torch.Generator().manual_seed(cfg.seed)
        acc, t0 = 0.0, time.perf_counter()
        for step in range(steps):
            idx = torch.from_numpy(idx_pool)[torch.randint(0, len(idx_pool), (cfg.batch_size,), generator=gen)]
            for gr in opt.param_groups:
                gr["lr"] = lr_at(cfg, step)
            p = forward(net, tr, idx, base)
            diff = (p - tr["target_pos"][idx]) * trmask[idx]
            loss = (diff.pow(2).sum() / (3 * trmask[idx].sum()) if "l2" in parts
                    else masked_l1(p, tr["target_pos"][idx], trmask[idx]).mean())
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if step in (0, 50) or step + 1 == steps:
                report(step, net, None, block_grad_norms(net))
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
            opt.step()
            acc += float(loss.detach())
            if (step + 1) % 50 == 0 or step + 1 == steps:
                report(step + 1, net, acc / ((step % 50) + 1), None)
                acc = 0.0
        return net, time.perf_counter() - t0

    if a.overfit > 0:
        one = sorted(set(clips))[0]
        sel = np.nonzero(clips == one)[0]
        e0 = float((loo[sel] - tr["target_pos"][sel]).norm(dim=2)[:, pix].mean()) * mm
        print(f"\noverfit one training clip ({one}, {len(sel)} frames, over its leave-one-clip-out base): "
              f"base {e0:.2f} mm")
        mean_res = (tr["target_pos"][sel] - loo[sel]).mean(0, keepdim=True)
        e_static = float((loo[sel] + mean_res - tr["target_pos"][sel]).norm(dim=2)[:, pix].mean()) * mm
        print(f"  the base plus one fixed image (the clip's mean residual): {e_static:.2f} mm "
              f"({e_static / e0:.2f}x the base)")
        for v in a.overfit_variants:
            def curve(step, net, loss, grads, v=v):
                if loss is not None and step % 100 == 0:
                    print(f"    {v} step {step}: training loss {loss:.5f}", flush=True)
            net, s = train(v.replace("+crossfit", ""), sel, loo, a.overfit, curve)
            with torch.no_grad():
                net.eval()
                pred = torch.cat([forward(net, tr, torch.from_numpy(b), loo) for b in np.array_split(sel, 4)])
            e = float((pred - tr["target_pos"][sel]).norm(dim=2)[:, pix].mean()) * mm
            print(f"  {v}: {e:.2f} mm after {a.overfit} steps ({e / e0:.2f}x the base; {s:.0f} s)", flush=True)

    print(f"\ntraining on all {len(clips)} frames, {a.steps} steps; validation over the base fitted on every "
          f"training frame (alone {err_mm(base_va, va):.2f} mm)")
    for v in a.variants:
        def report(step, net, loss, grads, v=v):
            if grads is not None:
                print(f"  {v} step {step} gradient norms: "
                      + ", ".join(f"{k} {x:.2e}" for k, x in grads.items()))
            else:
                e = err_mm(predict(net, va, base_va), va)
                print(f"  {v} step {step}: training loss {loss:.5f}, validation {e:.2f} mm "
                      f"({e / err_mm(base_va, va):.3f}x the base)", flush=True)
        train(v, np.arange(len(clips)), base_tr, a.steps, report)
    return 0


if __name__ == "__main__":
    sys.exit(main())
