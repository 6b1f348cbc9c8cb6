"""Where our error comes from, for one garment of a trained run: the networks' image error against simple
references, the fusion floor from exact images, and what each fusion stage adds or removes.

    .venv/bin/python experiments/error_budget.py --run runs/demo/run [--garment tshirt] [--fusion full]
        [--every 2] [--threads N] [--json OUT.json]

Image error is the masked mean absolute error in mm of decoded position images (normals: mean angle in
degrees) on held-out (test) and train frames, over interior and silhouette pixels (pixels of the
template's silhouette that touch its outside). References on the same frames:
- ``copy template``: the rest template's image;
- ``ridge (64 PCA)``: closed-form ridge regression from 64 principal components of the posed-body
  position images to the garment position image, fitted on every train frame;
- ``exact``: the ground truth's own images (the floor of the readout and fusion).
Fusion figures (RMSE, Hausdorff in mm, STED) are given per stage for exact and network images. The last
block says where the largest vertex errors sit (visible vs hidden vertices, and by height band).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))  # _common


def _boundary(mask: torch.Tensor) -> torch.Tensor:
    """(V, 1, H, W) bool silhouette pixels with a 4-neighbour outside it."""
    m = mask > 0.5
    pad = torch.nn.functional.pad(m.float(), (1, 1, 1, 1))
    inner = (pad[..., :-2, 1:-1] * pad[..., 2:, 1:-1] * pad[..., 1:-1, :-2] * pad[..., 1:-1, 2:]) > 0
    return m & ~inner


def _img_err(pred: torch.Tensor, gt: torch.Tensor, sel: torch.Tensor, kind: str) -> float:
    """Mean error over the selected pixels: mm for positions, degrees for normals."""
    sel = sel[None].expand(pred.shape[0], -1, -1, -1, -1)[:, :, 0]  # (B, V, H, W)
    if kind == "pos":
        e = (pred - gt).abs().mean(2) * 1000.0
    else:
        cos = (torch.nn.functional.normalize(pred, dim=2) * torch.nn.functional.normalize(gt, dim=2)).sum(2)
        e = torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))
    return float(e[sel].mean())


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", required=True)
    ap.add_argument("--data", help="dataset (default: the run's)")
    ap.add_argument("--garment", help="default: the run's first garment")
    ap.add_argument("--fusion", default="full", help="fusion preset whose stages are measured (default full: "
                    "the paper's stages one by one)")
    ap.add_argument("--every", type=int, default=2, help="use every k-th frame of each clip")
    ap.add_argument("--components", type=int, default=64, help="PCA components of the ridge reference")
    ap.add_argument("--threads", type=int)
    ap.add_argument("--json", help="also write the figures here")
    a = ap.parse_args()

    from skinfree.errors import SkinfreeError
    from skinfree.eval.metrics import hausdorff, rmse, sted
    from skinfree.fusion.fuse import FusionConfig
    from _common import open_run
    from skinfree.fusion.synthetic import oracle_images
    from skinfree.geometry.frames import to_body_frame
    from skinfree.threads import set_threads

    try:
        set_threads(a.threads)
        gp, g = open_run(a.run, a.data, a.garment, FusionConfig.preset(a.fusion))
    except SkinfreeError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    ds = gp.dataset
    tpl = ds.template(g)
    fuser = gp._fuser(g)
    rend = fuser.renderer
    enc = gp.cache.encoding()
    mask = rend.mask > 0.5
    edge = _boundary(rend.mask)
    regions = {"all": mask, "interior": mask & ~edge, "silhouette": edge}
    timg = gp.cache.template_images(g)
    copy = {"pos": enc.decode(timg["template_pos"], dim=1)[None], "nrm": (2 * timg["template_nrm"] - 1)[None]}

    body = ds.body()

    def frames_of(split: str, every: int):
        for cid in ds.clip_ids(split=split, template=g):
            clip = ds.load_clip(cid)
            bo = ds.pose_body(clip)
            t = list(range(0, clip.num_frames, every))
            root = bo.root_transform[t]
            gt = to_body_frame(torch.from_numpy(clip.garment_vertices[t]), root)
            bv = to_body_frame(bo.vertices[t], root)
            with torch.no_grad():
                net = gp.predict_images(g, bo.vertices, bo.root_transform, clip.body_shape, torch.tensor(t))
                bimg = gp.cache.render_body_images(bo.vertices[t], root, g, clip.body_shape)
            ex_pos, ex_nrm = oracle_images(rend, gt, tpl.faces)
            yield cid, dict(gt=gt, bv=bv, net=net, exact={"pos": ex_pos, "nrm": ex_nrm},
                            feat=bimg["body_pos"].flatten(1))

    print(f"{g}: {tpl.num_vertices} vertices, images {rend.height} px, run {a.run}", flush=True)
    train = list(frames_of("train", 1))
    test = list(frames_of("test", a.every))
    if not test:
        print("error: the dataset has no test clip of this garment", file=sys.stderr)
        return 2

    # ridge reference: PCA of the body position images -> garment position image (covered pixels)
    x = torch.cat([f["feat"] for _, f in train]).double()
    y = torch.cat([rend.pixels(f["exact"]["pos"]) for _, f in train]).flatten(1).double()
    mx, my = x.mean(0), y.mean(0)
    k = min(a.components, x.shape[0] - 1)
    _, _, vt = torch.linalg.svd(x - mx, full_matrices=False)
    basis = vt[:k].T  # (D, k)
    z = (x - mx) @ basis
    lam = 1e-3 * float((z * z).sum(0).mean())
    w = torch.linalg.solve(z.T @ z + lam * torch.eye(k, dtype=z.dtype), z.T @ (y - my))

    def ridge(f) -> torch.Tensor:
        pix = (((f["feat"].double() - mx) @ basis) @ w + my).float().view(f["feat"].shape[0], -1, 3)
        out = torch.zeros_like(f["exact"]["pos"])
        b, v, c, h, wd = out.shape
        flat = out.permute(0, 1, 3, 4, 2).reshape(b, v * h * wd, c)
        flat[:, rend.pix] = pix
        return flat.view(b, v, h, wd, c).permute(0, 1, 4, 2, 3)

    report: dict = {"garment": g, "run": str(a.run), "image_px": rend.height, "images": {}, "fusion": {}}
    print("\nimage error (position: mm, normal: degrees)      all  interior  silhouette")
    for split, items in (("test", test), ("train", [t for i, t in enumerate(train) if i % 3 == 0])):
        for what in ("network", "copy template", "ridge (64 PCA)"):
            for kind in ("pos", "nrm"):
                if what == "ridge (64 PCA)" and kind == "nrm":
                    continue
                errs = {}
                for r, sel in regions.items():
                    vals, n = 0.0, 0
                    for _, f in items:
                        pred = {"network": f["net"][kind], "copy template": copy[kind].expand_as(f["exact"][kind]),
                                "ridge (64 PCA)": ridge(f) if kind == "pos" else None}[what]
                        vals += _img_err(pred, f["exact"][kind], sel, kind) * len(f["gt"])
                        n += len(f["gt"])
                    errs[r] = vals / n
                key = f"{split}/{what}/{'f_p' if kind == 'pos' else 'f_n'}"
                report["images"][key] = errs
                print(f"{key:<44} {errs['all']:7.2f} {errs['interior']:9.2f} {errs['silhouette']:11.2f}", flush=True)

    print("\nfusion on held-out frames          stage        RMSE mm  Hausdorff mm   STED")
    worst: list[np.ndarray] = []
    for src in ("exact", "network"):
        acc: dict[str, list] = {}
        for cid, f in test:
            imgs = f["exact"] if src == "exact" else f["net"]
            res = fuser(imgs["pos"], imgs["nrm"], f["bv"], body.faces)
            for st, v in {**res.stages, "final": res.vertices}.items():
                acc.setdefault(st, []).append((float(rmse(v, f["gt"]).mean()), float(hausdorff(v, f["gt"]).mean()),
                                               float(sted(v.numpy(), f["gt"].numpy(), faces=tpl.faces)), len(v)))
            if src == "network":
                worst.append(((res.vertices - f["gt"]).norm(dim=-1) * 1000).numpy())
        for st, rows in acc.items():
            n = sum(r[3] for r in rows)
            m = [sum(r[i] * r[3] for r in rows) / n for i in range(3)]
            report["fusion"][f"{src}/{st}"] = dict(zip(("rmse_mm", "hausdorff_mm", "sted"), m))
            print(f"{src + ' images':<34} {st:<12} {m[0]:8.2f} {m[1]:13.2f} {m[2]:7.4f}")

    err = np.concatenate(worst).mean(0)  # (N,) mean error per vertex over the held-out frames
    vis = fuser.plan.visible.numpy()
    top = err >= np.quantile(err, 0.95)
    z = gp.cache.template_vertices(g)[:, 2]
    bands = np.quantile(z, [0, 0.25, 0.5, 0.75, 1.0])
    print(f"\nlargest vertex errors (network images, top 5 %: >= {np.quantile(err, 0.95):.1f} mm): "
          f"{100 * (~vis[top]).mean():.0f} % hidden (of all vertices {100 * (~vis).mean():.0f} %)")
    report["worst"] = {"p95_mm": float(np.quantile(err, 0.95)), "hidden_pct_top5": float(100 * (~vis[top]).mean()),
                       "hidden_pct_all": float(100 * (~vis).mean()), "by_height": {}}
    for i, name in enumerate(("bottom quarter", "lower middle", "upper middle", "top quarter")):
        sel = (z >= bands[i]) & (z <= bands[i + 1])
        report["worst"]["by_height"][name] = float(err[sel].mean())
        print(f"  {name:<15} mean {err[sel].mean():6.1f} mm, {100 * top[sel].mean():4.1f} % of its vertices in the top 5 %")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(report, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
