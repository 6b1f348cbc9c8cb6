"""Does the position network learn past its base when it trains on the base's held-out errors?

    .venv/bin/python benchmarks/bench_crossfit.py --data data/bench --garment dress [--steps 600]
        [--modes plain crossfit] [--threads N]

The CPU config's position network (64², kernel ridge base with motion history) trains ``--steps`` steps two ways,
from the same initial weights and batches:

- ``plain``: over the base fitted on every training frame, as ``skinfree train`` does. The base fits its own
  training frames much better than new ones, so the residual the network sees is smaller than at test time.
- ``crossfit``: over each training clip's prediction by a base fitted without that clip (stacked
  generalisation): the network sees the kind of error the base makes on motions it has not seen.

Both are tested over the base fitted on every training frame. Every 100 steps it prints the mean training loss
(masked L1, image units) and the test split's image error (3D distance, mean over garment pixels and frames,
mm, procedural / mocap / all); the first line gives the base alone.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time

import numpy as np
import torch

from _frames import stack_frames


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--steps", type=int, default=600)
    ap.add_argument("--modes", nargs="+", choices=("plain", "crossfit"), default=["plain", "crossfit"])
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.model import TransferNet, masked_l1
    from skinfree.model.network import fold_views, unfold_views
    from skinfree.threads import set_threads
    from skinfree.train.config import make_train_config
    from skinfree.train.trainer import lr_at

    set_threads(a.threads)
    if a.steps < 1:
        print("--steps must be at least 1", file=sys.stderr)
        return 2
    cfg = make_train_config("cpu")
    cfg.iterations = a.steps
    lags = tuple(cfg.model.history_lags())
    g = a.garment
    try:
        tr = stack_frames(a.data, "train", g, cfg.render.image_size, history=lags)
        te = stack_frames(a.data, "test", g, cfg.render.image_size, history=lags)
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for d in (tr, te):
        for k in ("template_pos", "body_pos", "target_pos", "body_pos_history"):
            if k in d:
                d[k] = d[k].float()
    mask, mm = tr["mask"].float(), tr["mm"]
    pix = mask[:, 0] > 0.5
    mocap = te["mocap"]
    hist = "body_pos_history" if lags else None

    def run_base(r, d: dict, idx: np.ndarray) -> torch.Tensor:
        s = torch.from_numpy(idx)
        return torch.cat([r([g] * len(b), d["body_pos"][b], d[hist][b] if hist else None) for b in s.split(64)])

    def fit(r, sel: np.ndarray) -> None:
        s = torch.from_numpy(np.nonzero(sel)[0])
        r.fit(g, tr["body_pos"][s], tr["target_pos"][s], mask, tr["template_pos"][0], tr[hist][s] if hist else None,
              tr["loose"], body_weight=tr["body_weight"])

    def image_error(pred: torch.Tensor) -> str:
        e = (pred - te["target_pos"]).norm(dim=2)[:, pix].mean(1) * mm
        return f"{float(e[~mocap].mean()):.2f} / {float(e[mocap].mean()):.2f} (all {float(e.mean()):.2f})"

    torch.manual_seed(0)
    net0 = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False)
    net0.ridge.for_modality("pos")
    unfitted = copy.deepcopy(net0.ridge)
    every = np.ones(len(tr["clip"]), bool)
    fit(net0.ridge, every)
    with torch.no_grad():
        base_te = run_base(net0.ridge, te, np.arange(len(te["clip"])))
        bases = {"plain": run_base(net0.ridge, tr, np.arange(len(tr["clip"])))}
        if "crossfit" in a.modes:
            oof = torch.zeros_like(tr["target_pos"])
            for c in sorted(set(tr["clip"])):
                r = copy.deepcopy(unfitted)
                held = tr["clip"] == c
                fit(r, ~held)
                oof[torch.from_numpy(np.nonzero(held)[0])] = run_base(r, tr, np.nonzero(held)[0])
            bases["crossfit"] = oof
    trmask = mask.unsqueeze(0).expand(len(tr["clip"]), *mask.shape)
    print(f"{g}: {len(tr['clip'])} training frames, {len(te['clip'])} test frames ({int(mocap.sum())} mocap); "
          f"{a.steps} steps of batch {cfg.batch_size}; test image error mm procedural / mocap")
    for m, b in bases.items():
        print(f"base alone: training masked L1 {float(masked_l1(b, tr['target_pos'], trmask).mean()):.5f} "
              f"({'each clip from a base without it' if m == 'crossfit' else 'fitted on these frames'})")
    print(f"base alone: test {image_error(base_te)}", flush=True)

    @torch.no_grad()
    def test(net: TransferNet) -> str:
        net.eval()
        out = []
        for s in torch.arange(len(te["clip"])).split(32):
            p = net(fold_views(te["template_pos"][s]), fold_views(te["body_pos"][s]), None, None,
                    fold_views(base_te[s]))
            out.append(unfold_views(p, te["body_pos"].shape[1]))
        net.train()
        return image_error(torch.cat(out))

    for mode in a.modes:
        net = copy.deepcopy(net0).train()
        params = [p for p in net.parameters() if p.requires_grad]
        opt = torch.optim.Adam(params, lr=cfg.optim.lr, betas=tuple(cfg.optim.betas))
        gen = torch.Generator().manual_seed(cfg.seed)
        t0, acc = time.perf_counter(), 0.0
        for step in range(a.steps):
            idx = torch.randint(0, len(tr["clip"]), (cfg.batch_size,), generator=gen)
            for gr in opt.param_groups:
                gr["lr"] = lr_at(cfg, step)
            p = net(fold_views(tr["template_pos"][idx]), fold_views(tr["body_pos"][idx]), None, None,
                    fold_views(bases[mode][idx]))
            loss = masked_l1(unfold_views(p, tr["body_pos"].shape[1]), tr["target_pos"][idx],
                             trmask[idx]).mean()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(params, cfg.optim.grad_clip)
            opt.step()
            acc += float(loss.detach())
            if (step + 1) % 100 == 0 or step + 1 == a.steps:
                n = (step % 100) + 1
                print(f"{mode} step {step + 1}: training loss {acc / n:.5f}, test {test(net)} "
                      f"({time.perf_counter() - t0:.0f} s)", flush=True)
                acc = 0.0
    return 0


if __name__ == "__main__":
    sys.exit(main())
