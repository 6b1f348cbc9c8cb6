"""How far closed-form maps of the current frame get: held-out position-image error of linear bases.

    .venv/bin/python benchmarks/bench_linear_bases.py --data data/bench --garment pants [--every 3]

On the dataset's train / test frames (every ``--every``-th, at ``--image-size``), the mean distance in mm
between the garment's position image and: the template; the global ridge (``model.base: ridge``); the ridge
over the pixel anchor without and with the nearest-body-pixel fill (``model.base_anchor``,
``model.base_anchor_fill``); the anchored kernel ridge at several kernel weights and widths
(``model.base_kernel``, ``model.base_kernel_width``, ``model.base_kernel_rank``); the filled anchor alone; the anchored ridge at other components and damping;
and a per-pixel local ridge on the body's tangents around each anchor. Procedural and mocap test clips
(``@`` in the clip name) apart; the last line names the best.
"""

from __future__ import annotations

import argparse
import sys

import torch

from _frames import stack_frames


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", required=True)
    ap.add_argument("--garment", required=True)
    ap.add_argument("--every", type=int, default=3, help="use every k-th frame")
    ap.add_argument("--image-size", type=int, default=64)
    ap.add_argument("--threads", type=int)
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.model.linear_base import RidgeBase, nearest_covered
    from skinfree.threads import set_threads

    set_threads(a.threads)
    g = a.garment

    def stack(split: str) -> dict:
        out = stack_frames(a.data, split, g, a.image_size, a.every)
        out["mask"] = out["mask"] > 0.5
        return out

    try:
        tr, te = stack("train"), stack("test")
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    mask = tr["mask"][:, 0]  # (V, H, W) garment silhouette
    v, h, w = mask.shape

    def err(pred: torch.Tensor, d: dict) -> tuple[float, float]:
        e = (pred - d["target_pos"]).norm(dim=2)[:, mask] * d["mm"]  # (B, P)
        return float(e[~d["mocap"]].mean()), float(e[d["mocap"]].mean())

    rows: list[tuple[str, tuple[float, float]]] = []

    def ridge(k: int, lam: float, anchor: bool, fill: bool = True, kernel: float = 0.0,
              width: float = 0.5, rank: int = 128) -> RidgeBase:
        rb = RidgeBase(k, lam, anchor=anchor, fill=fill, kernel=kernel, kernel_width=width, kernel_rank=rank)
        rb.fit(g, tr["body_pos"].float(), tr["target_pos"].float(), tr["mask"].float(), tr["template_pos"][0].float())
        return rb

    def run(rb: RidgeBase) -> torch.Tensor:
        return rb([g] * len(te["body_pos"]), te["body_pos"].float()).double()

    rows.append(("copy the template", err(te["template_pos"], te)))
    rows.append(("ridge, 32 components (global map)", err(run(ridge(32, 1.0, False)), te)))
    rows.append(("anchored ridge, no fill", err(run(ridge(32, 1.0, True, fill=False)), te)))
    rows.append(("anchored ridge, filled", err(run(ridge(32, 1.0, True)), te)))
    for kern, width, rank in ((3.0, 0.5, 128), (10.0, 0.5, 128), (30.0, 0.5, 128), (10.0, 0.25, 128),
                              (10.0, 1.0, 128), (10.0, 0.5, 0), (10.0, 0.5, 32)):
        name = f"anchored kernel ridge, kernel={kern:g}, width={width:g}, rank={rank or 'all'}"
        if (kern, width, rank) == (10.0, 0.5, 128):
            name += " (the CPU default)"
        rows.append((name, err(run(ridge(32, 1.0, True, kernel=kern, width=width, rank=rank)), te)))
    rows.append(("filled anchor alone", err(run(ridge(1, 1e9, True)), te)))
    for k, lam in ((8, 1.0), (16, 1.0), (64, 1.0), (32, 0.1), (32, 10.0)):
        rows.append((f"anchored ridge, k={k}, lambda={lam:g}", err(run(ridge(k, lam, True)), te)))

    # per-pixel ridge on the filled body image and its differences to 4 neighbours (step 4 px)
    cover = tr["body_pos"].abs().amax((0, 2)) > 0
    src = nearest_covered(cover).view(-1)
    if (src < 0).any():
        print("note: a view without body pixels; the local ridge reads pixel 0 there")

    def local_features(d: dict) -> tuple[torch.Tensor, torch.Tensor]:
        b = d["body_pos"]
        f = b.permute(0, 2, 1, 3, 4).reshape(len(b), 3, -1)[:, :, src.clamp(min=0)]
        f = f.reshape(len(b), 3, v, h, w).permute(0, 2, 1, 3, 4)
        feats = [f] + [f.roll(s, dims) - f for s, dims in ((4, -1), (-4, -1), (4, -2), (-4, -2))]
        x = torch.stack(feats, 2).permute(0, 1, 4, 5, 2, 3)[:, mask]  # (B, P, 5, 3)
        return x.reshape(len(b), x.shape[1], -1), f.permute(0, 1, 3, 4, 2)[:, mask]

    def as_image(p: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        out = torch.zeros_like(like).permute(0, 1, 3, 4, 2)
        out[:, mask] = p
        return out.permute(0, 1, 4, 2, 3)

    xtr, ftr = local_features(tr)
    xte, fte = local_features(te)
    y = tr["target_pos"].permute(0, 1, 3, 4, 2)[:, mask]
    mx, mr = xtr.mean(0), (y - ftr).mean(0)
    xc, rc = (xtr - mx).transpose(0, 1), (y - ftr - mr).transpose(0, 1)  # (P, T, K), (P, T, 3)
    gram = xc.transpose(1, 2) @ xc
    eye = torch.eye(gram.shape[-1], dtype=gram.dtype)
    reg = gram.diagonal(dim1=1, dim2=2).mean(1)[:, None, None] * eye + 1e-12 * eye
    wts = torch.linalg.solve(gram + reg, xc.transpose(1, 2) @ rc)
    pred = fte + mr + ((xte - mx).transpose(0, 1) @ wts).transpose(0, 1)
    rows.append(("local per-pixel ridge on body tangents", err(as_image(pred, te["target_pos"]), te)))

    n_tr, n_te = len(tr["body_pos"]), len(te["body_pos"])
    print(f"{g}: {n_tr} training, {n_te} held-out frames ({int(te['mocap'].sum())} mocap), {a.image_size} px; "
          "mean position-image error, mm")
    print(f"{'':70s} procedural   mocap")
    for name, (p, m) in rows:
        print(f"{name:70s} {p:10.2f} {m:7.2f}")
    best = min(rows, key=lambda r: sum(r[1]))
    print(f"best: {best[0]} ({best[1][0]:.2f} / {best[1][1]:.2f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
