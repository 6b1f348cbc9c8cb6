"""bf16 against fp32 on this CPU: matmul rate and the two CPU-config networks' inference time per frame.

    .venv/bin/python benchmarks/bench_bf16.py [--threads 1] [--seconds 4]

A frame is 2 views through both networks (f_p, f_n), in batches of 16 frames, garment tokens cached, under
``torch.autocast("cpu", torch.bfloat16)`` or in fp32. On a CPU with AMX bf16 matmuls are several times faster;
elementwise work is not. Timing only: the networks are untrained, so no accuracy is measured here.
"""

from __future__ import annotations

import argparse
import time

import torch

from _flops import cpu_label
from skinfree.model import TransferNet
from skinfree.threads import set_threads
from skinfree.train.config import make_train_config


def rate(fn, seconds: float) -> float:
    """Calls per second of ``fn`` over ``seconds`` (after one warm-up call)."""
    fn()
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        fn()
        n += 1
    return n / (time.perf_counter() - t0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--seconds", type=float, default=4.0)
    a = ap.parse_args()
    set_threads(a.threads)
    print(f"cpu: {cpu_label()}")
    m = torch.randn(1024, 1024)
    for name, x in (("fp32", m), ("bf16", m.bfloat16())):
        print(f"{name} 1024^2 matmul: {2 * 1024 ** 3 * rate(lambda: x @ x, a.seconds / 2) / 1e9:.0f} GFLOP/s")
    cfg = make_train_config("cpu", ["model.base=template", "model.base_anchor=false", "model.base_kernel=0"])
    torch.manual_seed(0)
    net = TransferNet(cfg.model, cfg.render.image_size, load_pretrained=False).eval()
    s, b = cfg.render.image_size, 32  # 16 frames x 2 views
    tpl = torch.rand(1, 3, s, s)
    with torch.no_grad():
        tok = net.encode_garment(tpl).expand(b, -1, -1).contiguous()
    x, body = tpl.expand(b, -1, -1, -1).contiguous(), torch.rand(b, 3, s, s)

    def forward(bf16: bool):
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            return net(x, body, tok)

    ms = {}
    for bf16 in (False, True):
        ms[bf16] = 1000 / rate(lambda: forward(bf16), a.seconds) / 16 * 2  # two networks per frame
        print(f"networks, {'bf16' if bf16 else 'fp32'}: {ms[bf16]:.1f} ms/frame")
    print(f"speed-up: {ms[False] / ms[True]:.2f}x")


if __name__ == "__main__":
    main()
