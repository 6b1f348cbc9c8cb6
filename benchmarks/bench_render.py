"""Render timings: template rasterisation, renderer build, forward+backward per frame, dataset item.

Run: ``.venv/bin/python benchmarks/bench_render.py`` (one thread; figures are medians of repeats).
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from _common import timeit  # noqa: E402
from render_testutil import body_garment, make_dataset  # noqa: E402
from skinfree.body import get_body  # noqa: E402
from skinfree.render import (  # noqa: E402
    AttributeRenderer,
    FrameImageDataset,
    front_back_cameras,
    rasterize_template,
)
from skinfree.geometry import vertex_normals  # noqa: E402


def sparse_operator(rend: AttributeRenderer) -> torch.Tensor:
    """The same renderer as a (V*H*W, N) CSR matrix, for comparison."""
    rows = rend.pix.repeat_interleave(3)
    m = torch.sparse_coo_tensor(  # noqa: invariants hold by construction
        torch.stack([rows, rend.vid.reshape(-1)]), rend.w.reshape(-1),
        (rend.num_views * rend.height * rend.width, rend.num_vertices),
    )
    return m.coalesce().to_sparse_csr()


def main() -> None:
    torch.set_num_threads(1)
    body = get_body()
    g = body_garment()
    meshes = {
        f"garment (body-cut shirt, {g.num_vertices} v, {len(g.faces)} f)": (g.vertices, g.faces),
        f"anny body ({body.num_vertices} v, {len(body.faces)} f)": (body.rest_vertices().numpy(), body.faces.numpy()),
    }
    print("== rasterisation per template, both views (float64 z-buffer) ==")
    for name, (v, f) in meshes.items():
        for res in (64, 128, 256):
            cams = front_back_cameras(v, res)
            t = timeit(lambda: rasterize_template(v, f, cams), repeat=3)
            r = rasterize_template(v, f, cams)
            tb = timeit(lambda: AttributeRenderer(r), repeat=3)
            print(f"{name:45s} {res:4d}px  raster {t * 1e3:7.1f} ms  renderer build {tb * 1e3:6.1f} ms  "
                  f"covered px {int(r.mask.sum())}")

    print("== render forward+backward per frame (garment, 256 px, 2 views) ==")
    v, f = g.vertices, g.faces
    rend = AttributeRenderer(rasterize_template(v, f, front_back_cameras(v, 256)))
    csr = sparse_operator(rend)
    for b, c in ((1, 3), (1, 6), (8, 6)):
        x = torch.rand(b, g.num_vertices, c, requires_grad=True)

        def fb():
            rend(x).sum().backward()

        def fb_sparse():
            y = (csr @ x.permute(1, 0, 2).reshape(g.num_vertices, b * c)).view(2, 256, 256, b, c)
            y.permute(3, 0, 4, 1, 2).contiguous().sum().backward()

        def fb_pixels():
            rend.render_pixels(x).sum().backward()

        tf = timeit(lambda: rend(x.detach()), repeat=10)
        t = timeit(fb, repeat=10)
        tp = timeit(fb_pixels, repeat=10)
        ts = timeit(fb_sparse, repeat=10)
        print(f"B={b} C={c}: images forward {tf * 1e3:6.2f} ms, forward+backward {t * 1e3:6.2f} ms "
              f"({t / b * 1e3:5.2f} ms/frame); covered pixels only (render_pixels) forward+backward "
              f"{tp * 1e3:6.2f} ms   [sparse CSR images: {ts * 1e3:6.2f} ms]")
    xv = torch.from_numpy(v).clone().requires_grad_(True)

    tgt_p, tgt_n = rend.pixels(rend(xv.detach()[None] + 0.01)), rend.pixels(rend(xv.detach()[None]))

    def fusion_step():
        n = vertex_normals(xv[None], f)
        loss = (rend.render_pixels(xv[None]) - tgt_p).abs().mean() + (rend.render_pixels((n + 1) / 2) - tgt_n).abs().mean()
        loss.backward()

    print(f"fusion-style step (position + normal L1 on covered pixels, backward to vertices): "
          f"{timeit(fusion_step, 10) * 1e3:.2f} ms")

    print("== dataset item (cached attributes -> 6 images, 2 views) ==")
    with tempfile.TemporaryDirectory() as d:
        root = make_dataset(Path(d) / "ds", frames=4)
        for res in (64, 128, 256):
            t0 = time.perf_counter()
            ds = FrameImageDataset(root, "train", image_size=res)
            build = time.perf_counter() - t0
            t = timeit(lambda: [ds[i] for i in range(len(ds))], repeat=3) / len(ds)
            print(f"{res:4d}px  first construction (rasters, encoding, clip caches) {build:5.2f} s  item {t * 1e3:5.2f} ms")
    print(f"(torch {torch.__version__}, 1 thread, numpy {np.__version__})")


if __name__ == "__main__":
    main()
