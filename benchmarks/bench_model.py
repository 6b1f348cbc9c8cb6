"""Transfer-network speed on this CPU: training samples/s, inference ms per frame, FLOPs, matmul ratio.

A frame is V=2 views through both networks (f_p and f_n). Inference uses the TransferPredictor, so the
garment template is encoded once per garment, not per frame. Achieved FLOP/s are compared with the machine's
fp32 matmul rate measured in the same run, on the same thread count.

    .venv/bin/python benchmarks/bench_model.py            # CPU default and paper configs
    .venv/bin/python benchmarks/bench_model.py --config cpu --threads 2
    .venv/bin/python benchmarks/bench_model.py --config cpu --compile   # + torch.compile (inductor, frozen weights)

The FLOPs include attention on the CPU (torch counts it as zero; `_flops.py`), and inference also times the
decoder on the whole batch against its default cache-sized chunks.
"""

from __future__ import annotations

import argparse
import time

import torch

from _flops import cpu_label, flop_counter
from skinfree.model import TransferNet, TransferPredictor, masked_l1, predict_views
from skinfree.model import decoder as decoder_mod
from skinfree.train.config import make_train_config
from skinfree.train.trainer import lr_at


def matmul_gflops(n: int = 1024, seconds: float = 2.0) -> float:
    a, b = torch.randn(n, n), torch.randn(n, n)
    for _ in range(3):
        a @ b
    reps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        a @ b
        reps += 1
    return 2 * n ** 3 * reps / (time.perf_counter() - t0) / 1e9


def flops(fn) -> float:
    with flop_counter() as fc:
        fn()
    return float(fc.get_total_flops())


def batch(cfg, n: int, views: int = 2) -> dict:
    s = cfg.render.image_size
    g = torch.Generator().manual_seed(0)
    t = torch.rand(1, views, 3, s, s, generator=g).expand(n, -1, -1, -1, -1).contiguous()
    lags = len(cfg.model.history_lags())
    return {"template": ["shirt"] * n, "template_pos": t, "body_pos": torch.rand(n, views, 3, s, s, generator=g),
            "target_pos": torch.rand(n, views, 3, s, s, generator=g),
            "mask": (torch.rand(n, views, 1, s, s, generator=g) > 0.3).float(),
            "body_pos_history": torch.rand(n, lags, views, 3, s, s, generator=g) if lags else None}


def fit_base(net, b: dict, modality: str) -> None:
    """Fit a ridge base to the random batch (its cost does not depend on the values)."""
    if net.ridge is None:
        return
    net.ridge.for_modality(modality)
    hist = b["body_pos_history"] if net.ridge.uses_history() else None
    ones = torch.ones_like(b["mask"][0])  # the garment's bones weigh the components at no cost to prediction
    net.ridge.fit("shirt", b["body_pos"], b["target_pos"], b["mask"][0], b["template_pos"][0], hist, body_weight=ones)


def bench(name: str, steps: int, frames: int, batch_size: int | None, compile_nets: bool = False) -> dict:
    cfg = make_train_config(name)
    bs = batch_size or cfg.batch_size
    torch.manual_seed(0)
    net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False)
    s = cfg.render.image_size
    one = torch.rand(1, 3, s, s)
    tok = net.encode_garment(one).detach()
    f_enc = flops(lambda: net.encode_garment(one))
    f_view = flops(lambda: net(one, one, tok))  # with the garment tokens cached
    f_frame = 2 * 2 * f_view  # 2 views x 2 networks
    # training: forward + backward + Adam on one network, frames of one garment
    params = [p for p in net.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=cfg.optim.lr)
    b = batch(cfg, max(bs, cfg.model.base_components + 1))
    fit_base(net, b, "pos")
    b = {k: v[:bs] if v is not None else None for k, v in b.items()}

    def step(i: int) -> None:
        for gr in opt.param_groups:
            gr["lr"] = lr_at(cfg, i)
        pred = predict_views(net, b["template_pos"], b["body_pos"], names=b["template"], history=b["body_pos_history"])
        loss = masked_l1(pred, b["target_pos"], b["mask"]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()

    def f_train() -> None:
        step(0)
    ft = flops(f_train)
    step(0)
    t0 = time.perf_counter()
    for i in range(steps):
        step(i)
    dt = (time.perf_counter() - t0) / steps
    train_sps = bs / dt
    # inference: both networks through the TransferPredictor (template tokens cached per garment)
    nets = {"pos": net.eval(), "nrm": TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False).eval()}
    fit_base(nets["nrm"], batch(cfg, max(bs, cfg.model.base_components + 1)), "nrm")
    pr = TransferPredictor(nets, cfg)
    tmpl = {m: torch.rand(2, 3, s, s) for m in nets}
    body = {m: torch.rand(frames, 2, 3, s, s) for m in nets}
    lags = pr.lags("shirt")
    hist = {"pos": torch.rand(frames, len(lags), 2, 3, s, s)} if lags else None
    pr.predict("shirt", tmpl, body, hist)
    reps = 2

    def timed(p: TransferPredictor) -> float:
        t0 = time.perf_counter()
        for _ in range(reps):
            p.predict("shirt", tmpl, body, hist)
        return (time.perf_counter() - t0) / reps / frames * 1e3

    # the decoder in its default cache-sized chunks against the whole batch at once, alternating (shared machine)
    chunk_bytes, chunked, whole = decoder_mod.INFER_CHUNK_BYTES, [], []
    for _ in range(3):
        chunked.append(timed(pr))
        decoder_mod.INFER_CHUNK_BYTES = 1 << 62
        whole.append(timed(pr))
        decoder_mod.INFER_CHUNK_BYTES = chunk_bytes
    ms = sum(chunked) / len(chunked)
    extra = {"one_batch_decoder_ms_frame": sum(whole) / len(whole), "infer_runs": chunked, "one_batch_runs": whole}
    if compile_nets:
        import torch._inductor.config as inductor

        inductor.freezing = True  # weights are constants at inference: prepacked, folded into fused kernels
        cpr = TransferPredictor({m: torch.compile(n) for m, n in nets.items()}, cfg)
        t0 = time.perf_counter()
        cpr.predict("shirt", tmpl, body, hist)
        extra["compile_s"] = time.perf_counter() - t0
        extra["compiled_ms_frame"] = timed(cpr)
        extra["eager_again_ms_frame"] = timed(pr)  # eager again, so drift shows
    return {**extra, "config": name, "image": s, "params_M": net.num_parameters() / 1e6,
            "trainable_M": net.num_parameters(True) / 1e6, "enc_gflop_view": f_enc / 1e9,
            "gflop_frame": f_frame / 1e9, "train_batch": bs, "train_gflop_step": ft / 1e9,
            "train_sps": train_sps, "train_gflops": ft / dt / 1e9, "infer_ms_frame": ms,
            "infer_gflops": f_frame / (ms / 1e3) / 1e9}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", action="append", help="cpu / paper / a YAML file (repeatable)")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--steps", type=int, default=5, help="timed training steps (CPU config)")
    ap.add_argument("--compile", action="store_true",
                    help="also time inference through torch.compile (inductor, frozen weights)")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    import logging

    logging.getLogger("skinfree").setLevel(logging.ERROR)
    mm = matmul_gflops()
    print(f"cpu: {cpu_label()}; threads {args.threads}; fp32 matmul (1024^3): {mm:.1f} GFLOP/s")
    rows = []
    for name in args.config or ["cpu", "paper"]:
        big = name == "paper"
        rows.append(bench(name, steps=1 if big else args.steps, frames=2 if big else 16, batch_size=2 if big else None,
                          compile_nets=args.compile))
    mm2 = matmul_gflops(seconds=1.0)  # the machine is shared: measure again and keep the mean
    mm = (mm + mm2) / 2
    for r in rows:
        print(f"\n[{r['config']}] {r['image']}x{r['image']}, {r['params_M']:.2f} M parameters "
              f"({r['trainable_M']:.2f} M trained); garment encoder {r['enc_gflop_view']:.2f} GFLOP/view")
        print(f"  inference: {r['gflop_frame']:.2f} GFLOP/frame (2 views x f_p, f_n; template cached), "
              f"{r['infer_ms_frame']:.1f} ms/frame, {r['infer_gflops']:.1f} GFLOP/s = "
              f"{r['infer_gflops'] / mm:.2f} x matmul rate")
        print(f"  decoder in cache-sized chunks {r['infer_ms_frame']:.1f} ms/frame "
              f"({' '.join(f'{x:.1f}' for x in r['infer_runs'])}), on the whole batch "
              f"{r['one_batch_decoder_ms_frame']:.1f} ({' '.join(f'{x:.1f}' for x in r['one_batch_runs'])}): "
              f"{r['infer_ms_frame'] / r['one_batch_decoder_ms_frame']:.2f}x")
        if "compiled_ms_frame" in r:
            print(f"  torch.compile: {r['compiled_ms_frame']:.1f} ms/frame after {r['compile_s']:.0f} s of compilation "
                  f"(eager {r['infer_ms_frame']:.1f}, again {r['eager_again_ms_frame']:.1f})")
        print(f"  training (one network, batch {r['train_batch']}): {r['train_sps']:.2f} samples/s, "
              f"{r['train_gflop_step']:.1f} GFLOP/step, {r['train_gflops']:.1f} GFLOP/s = "
              f"{r['train_gflops'] / mm:.2f} x matmul rate")
    print(f"\nmatmul rate used for the ratios: {mm:.1f} GFLOP/s (mean of two measurements)")


if __name__ == "__main__":
    main()
